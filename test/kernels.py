"""Kernels only the tests use: independent ways to compute what the package computes."""
import numba as nb

from hapticsub_ros.core.springs import JIT, add_pair, stiffness_block


@nb.njit(**JIT)
def stiffness_matvec(x, kh, edges, coef_a, coef_g, edge_vec, out):
    """out = K x with K = diag(Kh) + sum_e K_e (x_i - x_j) assembled (matrix-free)."""
    for i in range(x.shape[0]):
        for d in range(3):
            out[i, d] = kh[i] * x[i, d]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        fx, fy, fz = stiffness_block(coef_a[e], coef_g[e], edge_vec[e, 0], edge_vec[e, 1],
                                     edge_vec[e, 2], x, i, j)
        add_pair(out, i, j, fx, fy, fz)
