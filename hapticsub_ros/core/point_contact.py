"""The spread exponent of the point contact (issue 17), calibrated against the nodal contact.

A point contact holds the surface point under the tip, shared by its triangle's nodes with
barycentric weights w (`Simulator` with contact_model='point', `Stepper.step_point`). The
nodes' weighted displacement sum_k w_k u_k / |w| is held at s d, d the depth under the
tip, with the spread s = |w|^-gamma. At a node |w| = 1 and the press is the nodal one, bit
for bit. Between nodes the press is shared: with gamma = 0 a tissue whose nodes only stand
on their home springs takes the same force everywhere, but the mesh springs make a shared
press softer than a nodal one, and more so the deeper it goes (at x/L = 0.33 on the flat
patch a press at a fine edge's midpoint took 22% less force).

`point_exponents` finds gamma(x/L) so that a press at the midpoint of a fine edge next to
the calibration node takes the nodal force at the same depth (secant steps on the settled
force of the simulator itself); the same gamma holds the centroid of a fine triangle within
about 1% (docs/benchmarks/error_vs_runtime.md). `ExponentTable` interpolates it at run time.
"""
import warnings

import numpy as np

from hapticsub_ros.core.lut import _interp

# x/L at which the exponent is calibrated; between them it is interpolated linearly.
GRID = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)


class ExponentTable:
    """gamma(x/L): linear interpolation of calibrated exponents, held at the ends."""

    def __init__(self, x_over_l, gammas):
        self.x_over_l = np.asarray(x_over_l, dtype=np.float64)
        self.gammas = np.asarray(gammas, dtype=np.float64)
        self._lists = (self.x_over_l.tolist(), self.gammas.tolist())

    def __call__(self, x_over_l):
        return _interp(*self._lists, float(x_over_l))


def settled_force(sim, origin, tip, steps):
    """|force| after moving the tip from `origin` (just above the surface) to `tip` over
    steps / 2 steps, from rest, and holding it there for the rest."""
    sim.reset()
    force = np.zeros(3)
    for k in range(steps):
        ramp = min(1.0, (k + 1) / (steps // 2))
        got = sim.step(origin + (tip - origin) * ramp)
        force = force if got is None else got
    return float(np.linalg.norm(force))


def _press_points(sim, node):
    """(rest point and normal at `node`, the midpoint of a fine edge from it and its
    normal) in the configuration of a contact at `node`."""
    cfg = sim._config(node)
    mesh = cfg.mesh
    edges = mesh.edge_nodes
    at = np.nonzero((edges[:, 0] == node) | (edges[:, 1] == node))[0]
    e = edges[at[0]]
    other = int(e[1] if e[0] == node else e[0])
    normals = mesh.vertex_normals()
    mid = 0.5 * (mesh.node_rest[node] + mesh.node_rest[other])
    n_mid = normals[node] + normals[other]
    return (mesh.node_rest[node], normals[node]), (mid, n_mid / np.linalg.norm(n_mid))


def point_exponents(make_sim, node, *, grid=GRID, steps=600, rtol=2e-4, max_iter=8):
    """Calibrate gamma over `grid` (x/L) for contacts at coarse `node`.

    make_sim(contact_model, point_exponent) -> a Simulator. Returns an ExponentTable."""
    nodal = make_sim('node', 0.0)
    point = make_sim('point', 0.0)
    (x_node, n_node), (x_mid, n_mid) = _press_points(point, node)
    length = nodal.element_size
    gammas = []
    for q in grid:
        d = q * length
        above = 1e-3 * length
        target = settled_force(nodal, x_node + above * n_node, x_node - d * n_node, steps)

        def miss(gamma):
            point.point_exponent = float(gamma)
            return settled_force(point, x_mid + above * n_mid, x_mid - d * n_mid,
                                 steps) / target - 1.0
        g0, g1 = (gammas[-1] if gammas else 0.0), (gammas[-1] + 0.1 if gammas else 0.3)
        m0, m1 = miss(g0), miss(g1)
        for _ in range(max_iter):
            if abs(m1) <= rtol or m1 == m0:
                break
            g0, g1, m0 = g1, float(np.clip(g1 - m1 * (g1 - g0) / (m1 - m0), -1.0, 3.0)), m1
            m1 = miss(g1)
        if abs(m1) > rtol:
            warnings.warn(f'point contact: at x/L = {q} the exponent {g1:.4f} leaves the '
                          f'force {m1:+.2%} off the nodal one (not converged)')
        gammas.append(g1)
    return ExponentTable(grid, gammas)
