"""Bounds of the whole-mesh implicit step: the fastest this machine could run its
bytes and its arithmetic, measured here, against which `bench_core.py` sets each step.

- **Bandwidth bound**: the bytes a step must move (every array a pass touches, read or
  written once; `step_counts`) at the copy bandwidth this core measures for arrays of the
  step's working-set size (in L2 at a few thousand nodes, beyond it from L3/memory), times
  the threads (each core streams its own part).
- **Arithmetic bound**: the step's floating-point operations at the peak rate of a
  vectorised multiply-add loop in L1, plus its square roots and divisions at the rate of a
  vectorised 1 / sqrt(x) loop; divided among the threads.

Neither is reachable: the edge passes gather and scatter by node index, which numba (LLVM)
compiles to scalar loads and stores, and those (about 60 memory operations an edge in the
assembly) bound the step long before either of these does. The bounds say how far the step
is from the machine, not what it could become.
"""
import time

import numba as nb
import numpy as np

from hapticsub_ros.core.springs import FAST

# Bytes an edge and a node move in the assembly and in one CG iteration of
# `core/step/fullstep.py`, each array read or written once a pass (reuse within a pass is free),
# and the flops likewise, read off its loops.
ASSEMBLY_EDGE_BYTES = 12 + 16 + 40      # ids and ends; rest length and Km; terms written
ASSEMBLY_NODE_BYTES = (124 + 144) + (24 + 24) + (72 + 144) + (72 + 24) + (76 + 72)
#   gather: its index, x v x0 dv, m Kh D read, 6 work vectors written; diag(A) started from
#   the nodes' part; edges: x v dv read, b r diag read and written; first: r diag b read,
#   1 / diag written; advance: its index and 3 read, x v dv written
ITERATION_EDGE_BYTES = 8 + 40           # ends, terms
ITERATION_NODE_BYTES = (24 + 48) + (120 + 48) + (96 + 48)
#   product: p read, q read and written; update: 5 read, 2 written; direction: r, 1 / diag,
#   the previous p and the nodes' diagonal read, p and q written
ASSEMBLY_EDGE_FLOPS = 93     # geometry 8, terms 8, scales 5, two blocks with their
#                              differences 36, b r diag 18, the adds into both ends 18
ASSEMBLY_NODE_FLOPS = 31 + 3 * 7 + 3 * 3                       # gather, first, advance
ITERATION_EDGE_FLOPS = 33     # difference 3, d . w 5, block 10, p . K p and its sum 9, adds 6
ITERATION_NODE_FLOPS = 3 * 15   # direction 6, update 9 a component


def step_counts(n_nodes, n_edges, cg_its):
    """(bytes, flops, square roots + divisions, working-set bytes) of one whole-mesh step."""
    moved = n_edges * (ASSEMBLY_EDGE_BYTES + cg_its * ITERATION_EDGE_BYTES) + \
        n_nodes * (ASSEMBLY_NODE_BYTES + cg_its * ITERATION_NODE_BYTES)
    flops = n_edges * (ASSEMBLY_EDGE_FLOPS + cg_its * ITERATION_EDGE_FLOPS) + \
        n_nodes * (ASSEMBLY_NODE_FLOPS + cg_its * ITERATION_NODE_FLOPS)
    roots = 2 * n_edges + 3 * n_nodes        # 1/sqrt a spring, 1/diag a component
    # the edges' index (eid, both ends in part and in mesh order) and terms; the mesh's x v
    # x0 dv, its m Kh D, the 9 work vectors
    working = n_edges * (20 + 16 + 40) + n_nodes * (4 * 24 + 24 + 9 * 24)
    return moved, flops, roots, working


@nb.njit(fastmath={'contract'}, cache=True)
def _fma_chain(x, out):
    """8 independent multiply-add chains of 16 steps an element: 256 flops, no memory
    (contraction only: reassociated, the chains would fold into one multiply-add)."""
    for i in range(x.shape[0]):
        v = x[i]
        a0, a1, a2, a3, a4, a5, a6, a7 = v, v + 1, v + 2, v + 3, v + 4, v + 5, v + 6, v + 7
        for _ in range(16):
            a0 = a0 * 0.999 + 0.001
            a1 = a1 * 0.999 + 0.001
            a2 = a2 * 0.999 + 0.001
            a3 = a3 * 0.999 + 0.001
            a4 = a4 * 0.999 + 0.001
            a5 = a5 * 0.999 + 0.001
            a6 = a6 * 0.999 + 0.001
            a7 = a7 * 0.999 + 0.001
        out[i] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7


@nb.njit(**FAST)
def _rsqrt(x, out):
    """1 / sqrt(x) with the step kernels' flags (springs.FAST)."""
    for i in range(x.shape[0]):
        out[i] = 1.0 / np.sqrt(x[i])


@nb.njit(fastmath=True, cache=True)
def _copy(src, dst):
    for i in range(src.shape[0]):
        dst[i] = src[i]


def _best(fn, repeats=30):
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, time.perf_counter_ns() - t0)
    return best * 1e-9


def rates():
    """(peak GFLOP/s, 1/sqrt per second) of one core, vectorised, data in L1."""
    x = np.random.default_rng(0).random(2048) + 0.5
    out = np.empty_like(x)
    flops = 2048 * (8 * 16 * 2 + 7)
    peak = flops / _best(lambda: _fma_chain(x, out)) / 1e9
    y = np.random.default_rng(1).random(16384) + 0.5
    roots = 16384 / _best(lambda: _rsqrt(y, np.empty_like(y)), 100)
    return peak, roots


def copy_bandwidth(n_bytes):
    """Bytes read + written per second by one core copying arrays of n_bytes / 2 each."""
    n = max(1024, int(n_bytes / 16))
    src, dst = np.ones(n), np.empty(n)
    return 2 * src.nbytes / _best(lambda: _copy(src, dst), 10)


def bounds(n_nodes, n_edges, cg_its, threads, peak, roots):
    """(MB a step, bandwidth bound us, arithmetic bound us) on `threads` cores."""
    moved, flops, n_roots, working = step_counts(n_nodes, n_edges, cg_its)
    bw = copy_bandwidth(working / threads)
    bandwidth_us = moved / (bw * threads) * 1e6
    arithmetic_us = (flops / (peak * 1e9) + n_roots / roots) / threads * 1e6
    return moved / 1e6, bandwidth_us, arithmetic_us
