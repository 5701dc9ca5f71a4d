"""The whole-mesh step's edge product against other layouts of the same loop, one thread
(issue 16): what limits `core/fullstep.py` on this CPU, measured rather than argued.

Every row computes q += K p over all edges of an icosphere (K_e = a I + g d d^T, the terms
of `fullstep`), nanoseconds an edge:

- **edge scatter**: `fullstep._product_edges` itself, edges in `Parts` order (sorted by
  their lower end), both ends written, p . K p summed;
- **without the p . K p sum**: the same loop without its one loop-carried sum;
- **random order**, **interleaved order** (four runs of the sorted list taken in turn, so
  that consecutive edges never share a node and no add waits on the one before it through
  memory): whether locality or a chain through memory sets the pace;
- **node-major with vector gathers**: each node sums its own row from its neighbours
  (padded to the largest valence, one array a component), in a `prange` loop, where numba
  marks the arrays as not aliased and LLVM emits vector gathers (counted);
- **gather floor**: reading both ends of every edge, no arithmetic, no stores.

`loop_instructions` counts the machine instructions of the edge-scatter loop's body (one
edge an iteration), so that ns an edge compares with how fast this core issues them.
"""
import re
import time

import numba as nb
import numpy as np

from hapticsub_ros.core import fullstep
from hapticsub_ros.core.springs import FAST

FLOOR = 'gather floor (both ends read)'   # bench's row that reads and does nothing else
GATHER_KW = dict(fastmath=True, parallel=True, boundscheck=False, error_model='numpy',
                 cache=True)


@nb.njit(**FAST)
def _product_no_sum(ei, ej, p, ea, eg, ex, ey, ez, q):
    """`fullstep._product_edges` without its p . K p sum."""
    for k in range(ei.shape[0]):
        i, j = ei[k], ej[k]
        kx, ky, kz = fullstep._block(ea[k], eg[k], ex[k], ey[k], ez[k], p[i] - p[j],
                                     p[i + 1] - p[j + 1], p[i + 2] - p[j + 2])
        fullstep._add3(q, i, kx, ky, kz)
        fullstep._add3(q, j, -kx, -ky, -kz)


@nb.njit(**GATHER_KW)
def _product_node_major(px, py, pz, nbr, ta, tg, tx, ty, tz, qx, qy, qz):
    """q_i = sum over i's neighbour slots s (nbr[s, i]; padding: i itself, zero terms) of
    K_is (p_i - p_j), one array a component, the slots' terms slot-major."""
    n = px.shape[0]
    for i in nb.prange(n):
        pix, piy, piz = px[i], py[i], pz[i]
        ax = ay = az = 0.0
        for s in range(nbr.shape[0]):
            k = s * n + i
            j = nbr[s, i]
            wx, wy, wz = pix - px[j], piy - py[j], piz - pz[j]
            sg = tg[k] * (tx[k] * wx + ty[k] * wy + tz[k] * wz)
            ax += ta[k] * wx + sg * tx[k]
            ay += ta[k] * wy + sg * ty[k]
            az += ta[k] * wz + sg * tz[k]
        qx[i], qy[i], qz[i] = ax, ay, az


def _slots(n, ei, ej, terms):
    """The edges (ends 3 x node) as padded neighbour slots: (nbr (S, n), the 5 terms as
    S * n arrays, slot-major). Each end's slot holds the edge's own terms: K_e = a I +
    g d d^T does not change with the sign of d."""
    i, j = ei // 3, ej // 3
    ends = np.concatenate([i, j])
    count = np.bincount(ends, minlength=n)
    order = np.argsort(ends, kind='stable')
    slot = np.empty(len(ends), dtype=np.int64)
    slot[order] = np.arange(len(ends)) - np.repeat(np.cumsum(count) - count, count)
    nbr = np.tile(np.arange(n, dtype=np.uint32), (int(count.max()), 1))
    nbr[slot, ends] = np.concatenate([j, i])
    slotted = []
    for t in terms:
        flat = np.zeros(nbr.size)
        flat[slot * n + ends] = np.concatenate([t, t])
        slotted.append(flat)
    return nbr, slotted


def loop_instructions(fn, flags, *args):
    """(The machine instructions of the body of the largest loop of `fn`, a list of lines;
    the vector gathers in all its code), compiled afresh with `flags` (numba does not
    inspect cached code)."""
    fresh = nb.njit(**dict(flags, cache=False))(fn.py_func)
    fresh(*args)
    asm = '\n'.join(fresh.inspect_asm().values())
    return _largest_loop(asm), len(re.findall(r'\bvgather', asm))


def _largest_loop(asm):
    """The largest loop body of the compiled function itself (the listing's first function;
    numba's CPython wrapper follows it)."""
    wrapper = asm.find('_ZN7cpython')
    if wrapper >= 0:
        asm = asm[:wrapper]
    lines = [line.split('#')[0].strip() for line in asm.splitlines()]
    at, largest = {}, []
    for k, line in enumerate(lines):
        label = re.match(r'^(\.LBB\w+):$', line)
        if label:
            at[label.group(1)] = k
        jump = re.match(r'^j\w+\s+(\.LBB\w+)$', line)
        if jump and jump.group(1) in at:          # a backward jump closes a loop
            body = [x for x in lines[at[jump.group(1)] + 1:k + 1]
                    if x and not x.startswith('.') and not x.endswith(':')]
            largest = max(largest, body, key=len)
    return largest


def _interleaved(n_edges, runs=4):
    """The sorted list cut into `runs` runs, taken in turn an edge each (0, L, 2L, 3L, 1,
    L + 1, ...): consecutive edges lie a quarter of the mesh apart."""
    k = np.arange(n_edges)
    length = -(-n_edges // runs)
    return np.argsort((k % length) * runs + k // length, kind='stable')


def interleaved_medians(cands, rounds=15, reps=40):
    """{label: median over rounds of each round's median [us]}, the candidates taken in
    turn every round, so that host noise falls on all alike."""
    for fn in cands.values():
        fn()
    got = {label: [] for label in cands}
    for _ in range(rounds):
        for label, fn in cands.items():
            samples = np.empty(reps)
            for r in range(reps):
                t0 = time.perf_counter_ns()
                fn()
                samples[r] = time.perf_counter_ns() - t0
            got[label].append(np.median(samples) / 1e3)
    return {label: float(np.median(v)) for label, v in got.items()}


def bench(mesh):
    """({row label: ns an edge} for `mesh`, one thread; (instructions in the edge
    scatter's loop, vector gathers in the node-major loop))."""
    pt = fullstep.Parts(mesh.node_rest, mesh.edge_nodes, 1)
    rng = np.random.default_rng(0)
    e, n = pt.n_slots, mesh.n_nodes
    terms = [rng.random(e) for _ in range(5)]
    p, q = rng.random(3 * n), np.zeros(3 * n)

    def scatter(fn, order):
        ei, ej = pt.ei[order].copy(), pt.ej[order].copy()
        ts = [t[order].copy() for t in terms]
        return lambda: fn(ei, ej, p, *ts, q)

    nbr, slotted = _slots(n, pt.ei.astype(np.int64), pt.ej.astype(np.int64), terms)
    comps = [np.ascontiguousarray(p.reshape(-1, 3)[:, c]) for c in range(3)]
    out = [np.zeros(n) for _ in range(3)]
    floor_out = np.zeros(e)
    rows = {
        'edge scatter (fullstep)': scatter(fullstep._product_edges, np.arange(e)),
        'edge scatter without the p . K p sum': scatter(_product_no_sum, np.arange(e)),
        'edge scatter, random order': scatter(fullstep._product_edges, rng.permutation(e)),
        'edge scatter, interleaved order': scatter(fullstep._product_edges, _interleaved(e)),
        'node-major with vector gathers': lambda: _product_node_major(*comps, nbr, *slotted,
                                                                      *out),
        FLOOR: lambda: gather_sum(p, pt.ei, pt.ej, floor_out),
    }
    ambient = nb.get_num_threads()
    nb.set_num_threads(1)
    try:
        result = {label: us * 1e3 / e for label, us in interleaved_medians(rows).items()}
    finally:
        nb.set_num_threads(ambient)
    body, _ = loop_instructions(fullstep._product_edges, FAST, pt.ei, pt.ej, p, *terms, q)
    body = len(body)
    _, gathers = loop_instructions(_product_node_major, GATHER_KW, *comps, nbr, *slotted,
                                   *out)
    return result, (body, gathers)


@nb.njit(**FAST)
def gather_sum(x, ei, ej, out):
    """out_e = x at the edge's two ends: the bare gather of a product pass."""
    for k in range(ei.shape[0]):
        out[k] = x[ei[k]] + x[ej[k]]
