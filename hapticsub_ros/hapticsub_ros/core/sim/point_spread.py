"""The spread of the point contact, calibrated against the nodal contact.

A point contact holds the surface point under the tip, shared by its triangle's nodes
(`Simulator` with contact_kind='point', `Stepper.step_point`). With the point's
barycentric coordinates b, the nodes get the weights w = b^2 / |b|^2: they sum to 1 and,
unlike b, fall to zero with zero slope at the triangle's edges, so a node leaves or joins
the held set without an impulse (with w = b a slide at 100 mm/s, 10 mm deep, over the
hemisphere's pole stepped the force by 1.6% in 1 ms, 0.7% with b^2). The nodes' weighted
displacement sum_k w_k u_k / |w| is held at s d, d the depth under the tip, s the spread.
At a node |w| = 1 and s = 1: the press is the nodal one, bit for bit. Between nodes the
press is shared: s = 1 is right for a tissue whose nodes only stand on their home springs,
but the mesh springs make a shared press softer, more so the deeper it goes.

`point_spreads` finds s at two points of a fine edge next to the calibration node, its
midpoint (|w|^2 = 1/2) and its third (|w|^2 = 0.68), so that a press there takes the nodal
force at the same depth (secant steps on the simulator's own settled force), on a grid of
x/L. `SpreadTable` interpolates log s linearly in log |w|^2 between 1, 0.68 and 1/2, takes
the power law of the midpoint (log s proportional to log |w|^2) below 1/2, inside a
triangle (the centroid: 1/3), and interpolates linearly in x/L.
"""
import math
import warnings

import numpy as np

from hapticsub_ros.core.files import disk_cache
from hapticsub_ros.core.files.lut import interp

# x/L at which the spread is calibrated; between them it is interpolated linearly.
GRID = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
# |w|^2 of the calibration points on a fine edge: its midpoint and its third.
KNOTS = (0.5, 0.68)


def cache_path(key):
    """The file a spread calibrated for `key` (everything it depends on) is kept in
    (core/files/disk_cache.py): computed once a machine, not at every node start."""
    return disk_cache.path('spread', key)


def load_spread(path):
    """The SpreadTable kept at `path`, or None (none there, or unreadable)."""
    doc = disk_cache.read(path)
    try:
        return SpreadTable(doc['x_over_l'], doc['at_mid'], doc['at_third'])
    except (KeyError, TypeError, ValueError):
        return None


def store_spread(path, table):
    """Keep `table` at `path` (disk_cache.write: atomic, an unwritable folder no error)."""
    disk_cache.write(path, {'x_over_l': table.x_over_l.tolist(),
                            'at_mid': table.at_mid.tolist(),
                            'at_third': table.at_third.tolist()})


def power_spread(gamma):
    """The spread s = (|w|^2)^(-gamma / 2) for every depth (a fixed exponent)."""
    return lambda w2, _x_over_l: w2 ** (-0.5 * gamma)


class SpreadTable:
    """s(|w|^2, x/L) from spreads calibrated at KNOTS over a grid of x/L."""

    def __init__(self, x_over_l, at_mid, at_third):
        self.x_over_l = np.asarray(x_over_l, dtype=np.float64)
        self.at_mid = np.asarray(at_mid, dtype=np.float64)
        self.at_third = np.asarray(at_third, dtype=np.float64)
        self._lists = (self.x_over_l.tolist(), np.log(self.at_mid).tolist(),
                       np.log(self.at_third).tolist())
        self._log_knots = (math.log(KNOTS[0]), math.log(KNOTS[1]))

    def __call__(self, w2, x_over_l):
        if w2 >= 1.0:
            return 1.0
        grid, mid, third = self._lists
        x = float(x_over_l)
        l_mid, l_third = interp(grid, mid, x), interp(grid, third, x)
        k_mid, k_third = self._log_knots
        lq = math.log(w2)
        if lq >= k_third:       # between a node (log s = 0) and the third
            return math.exp(l_third * lq / k_third)
        if lq >= k_mid:         # between the third and the midpoint
            return math.exp(l_third + (l_mid - l_third) * (lq - k_third) / (k_mid - k_third))
        return math.exp(l_mid * lq / k_mid)   # inside a triangle: the midpoint's power law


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
    """(point, unit normal) at `node`, at the midpoint of a fine edge from it and at the
    third of that edge (barycentric 2/3, 1/3), in the configuration of a contact there."""
    cfg = sim.configs.get(node)
    mesh = cfg.mesh
    edges = mesh.edge_nodes
    e = edges[np.nonzero((edges[:, 0] == node) | (edges[:, 1] == node))[0][0]]
    other = int(e[1] if e[0] == node else e[0])
    normals = mesh.vertex_normals()
    out = []
    for b in (1.0, 0.5, 2.0 / 3.0):
        n = b * normals[node] + (1.0 - b) * normals[other]
        out.append((b * mesh.node_rest[node] + (1.0 - b) * mesh.node_rest[other],
                    n / np.linalg.norm(n)))
    return out


def _solve_spread(miss, guess, rtol, max_iter, what):
    """The spread s with miss(s) = 0 (secant from guess), warned about when not found."""
    s0, s1 = guess, guess * 1.05
    m0, m1 = miss(s0), miss(s1)
    for _ in range(max_iter):
        if abs(m1) <= rtol or m1 == m0:
            break
        s0, s1, m0 = s1, float(np.clip(s1 - m1 * (s1 - s0) / (m1 - m0), 0.5, 4.0)), m1
        m1 = miss(s1)
    if abs(m1) > rtol:
        warnings.warn(f'point contact: at {what} the spread {s1:.4f} leaves the force '
                      f'{m1:+.2%} off the nodal one (not converged)')
    return s1


def point_spreads(make_sim, node, *, grid=GRID, steps=600, rtol=2e-4, max_iter=8):
    """Calibrate the spread over `grid` (x/L) for contacts at coarse `node`.

    make_sim(contact_kind, point_spread) -> a Simulator. Returns a SpreadTable."""
    nodal = make_sim('node', 0.0)
    point = make_sim('point', 0.0)
    (x_node, n_node), *shared = _press_points(point, node)
    length = nodal.element_size
    above = 1e-3 * length
    spreads = {k: [] for k in KNOTS}
    for q in grid:
        d = q * length
        target = settled_force(nodal, x_node + above * n_node, x_node - d * n_node, steps)
        for knot, (x, n) in zip(KNOTS, shared):
            def miss(s, x=x, n=n):
                point.point_spread = lambda _w2, _x: s
                return settled_force(point, x + above * n, x - d * n, steps) / target - 1.0
            got = spreads[knot]
            got.append(_solve_spread(miss, got[-1] if got else 1.0, rtol, max_iter,
                                     f'x/L = {q}, |w|^2 = {knot}'))
    return SpreadTable(grid, spreads[KNOTS[0]], spreads[KNOTS[1]])
