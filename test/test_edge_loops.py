"""The layouts that benchmarks/edge_loops.py races against the whole-mesh step's edge
product compute that same product, so that its table compares like with like."""
import numpy as np

from benchmarks import edge_loops
from hapticsub_ros.core import fullstep
from meshes import dome


def _case():
    mesh = dome(2)
    pt = fullstep.Parts(mesh.node_rest, mesh.edge_nodes, 1)
    rng = np.random.default_rng(3)
    terms = [rng.random(pt.n_slots) for _ in range(5)]
    return mesh.n_nodes, pt, terms, rng.random(3 * mesh.n_nodes)


def test_every_layout_gives_the_edge_scatters_product():
    n, pt, terms, p = _case()
    want = np.zeros(3 * n)
    fullstep._product_edges(pt.ei, pt.ej, p, *terms, want)
    no_sum = np.zeros(3 * n)
    edge_loops._product_no_sum(pt.ei, pt.ej, p, *terms, no_sum)
    nbr, slotted = edge_loops._slots(n, pt.ei.astype(np.int64), pt.ej.astype(np.int64),
                                     terms)
    comps = [np.ascontiguousarray(p.reshape(-1, 3)[:, c]) for c in range(3)]
    out = [np.zeros(n) for _ in range(3)]
    edge_loops._product_node_major(*comps, nbr, *slotted, *out)
    node_major = np.stack(out, axis=1).reshape(-1)
    scale = np.abs(want).max()
    assert np.abs(no_sum - want).max() <= 1e-12 * scale
    assert np.abs(node_major - want).max() <= 1e-12 * scale
    # every real edge in two slots; the padding slots point at the node itself, zero terms
    assert np.count_nonzero(slotted[0]) == 2 * pt.n_slots
    padding = slotted[0].reshape(nbr.shape) == 0.0
    assert padding.any()      # the dome's border nodes have fewer neighbours
    assert np.all(nbr[padding] == np.nonzero(padding)[1])
    assert all(np.all(t.reshape(nbr.shape)[padding] == 0.0) for t in slotted)


def test_the_interleaved_order_keeps_neighbouring_edges_apart():
    n, pt, _terms, _p = _case()
    order = edge_loops._interleaved(pt.n_slots)
    assert np.array_equal(np.sort(order), np.arange(pt.n_slots))
    ends = np.stack([pt.ei[order], pt.ej[order]], axis=1)
    shared = [len(set(a) & set(b)) for a, b in zip(ends[:-1], ends[1:])]
    assert sum(shared) == 0


def test_the_loop_count_reads_the_compiled_loop():
    n, pt, terms, p = _case()
    body, gathers = edge_loops.loop_instructions(fullstep._product_edges, fullstep.FAST,
                                                 pt.ei, pt.ej, p, *terms, np.zeros(3 * n))
    # one edge an iteration: its two 32-bit end indices loaded once each
    assert sum(1 for x in body if x.startswith('movl') and '(' in x) == 2
    assert 25 <= len(body) <= 100    # 19 loads, 6 stores and the arithmetic of one edge
    assert gathers == 0
