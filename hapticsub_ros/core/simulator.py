"""The haptic simulator: mesh, constants, integrator and subdivision state in one object.

`Simulator.step(tip)` advances one haptic step for a stylus tip position and returns the
reaction force on the stylus. The contact ('point', the shipped scenes'; issue 17): the
point of the rest surface whose normal line passes through the tip is held at the tip's
depth, shared by its triangle's nodes (`point_under`, `point_contact.py`); 'node' (the
paper's model): the node nearest the tip is held at the tip's projection on its normal
line. Either way the contact lasts while the tip is below the rest surface, and the k-ring
of the nearest coarse node is subdivided on contact, re-subdivided when that node changes,
and coarsened on release. Configurations are built once and cached, so an event costs a
state transfer.
"""
import hashlib
import math
import pickle
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.integrators import Stepper
from hapticsub_ros.core.point_contact import power_spread
from hapticsub_ros.core.springs import JIT, mesh_energy
from hapticsub_ros.core.subdivision import Topology, coarse_refinement, \
    identity_refinement, refine, transfer_state


@nb.njit(**JIT)
def nearest_rest_node(rest, tip, current):
    """(nearest node, its distance, distance of node `current`) from `tip` to rest nodes."""
    best, best_d2, cur_d2 = -1, np.inf, np.inf
    for i in range(rest.shape[0]):
        d2 = (rest[i, 0] - tip[0]) ** 2 + (rest[i, 1] - tip[1]) ** 2 + (rest[i, 2] - tip[2]) ** 2
        if d2 < best_d2:
            best, best_d2 = i, d2
        if i == current:
            cur_d2 = d2
    return best, np.sqrt(best_d2), np.sqrt(cur_d2)


@nb.njit(inline='always', **JIT)
def _sub_dot(pts, i, j, k, q):
    """(x_i - x_j) . (x_k - q) for rows i, j, k of pts and a point q (3,)."""
    return (pts[i, 0] - pts[j, 0]) * (pts[k, 0] - q[0]) + \
        (pts[i, 1] - pts[j, 1]) * (pts[k, 1] - q[1]) + \
        (pts[i, 2] - pts[j, 2]) * (pts[k, 2] - q[2])


@nb.njit(**JIT)
def closest_on_triangle(pts, a, b, c, p):
    """Barycentric weights (u, v, w) of the point of triangle (pts[a], pts[b], pts[c])
    closest to p (Ericson, Real-Time Collision Detection, 5.1.5): exact zeros outside the
    nearest feature. Scalar arithmetic only (no temporary arrays in the haptic loop)."""
    # ab . ap = (b - a) . (p - a) = -((b - a) . (a - p)), and so on.
    d1, d2 = -_sub_dot(pts, b, a, a, p), -_sub_dot(pts, c, a, a, p)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3, d4 = -_sub_dot(pts, b, a, b, p), -_sub_dot(pts, c, a, b, p)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5, d6 = -_sub_dot(pts, b, a, c, p), -_sub_dot(pts, c, a, c, p)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return 1.0 - v - w, v, w


@nb.njit(**JIT)
def contact_point(rest, tris, candidates, tip, weights):
    """The point of the rest surface closest to `tip` over the triangles `candidates`:
    returns its triangle (an index into tris) and writes its barycentric weights (3,)."""
    best, best_d2 = -1, np.inf
    for t in candidates:
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        u, v, w = closest_on_triangle(rest, a, b, c, tip)
        d2 = 0.0
        for d in range(3):
            e = u * rest[a, d] + v * rest[b, d] + w * rest[c, d] - tip[d]
            d2 += e * e
        if d2 < best_d2:
            best, best_d2 = t, d2
            weights[0], weights[1], weights[2] = u, v, w
    return best


@nb.njit(**JIT)
def cast_onto(pts, tris, candidates, o, n, weights):
    """The triangle of `candidates` that the line o + s n crosses nearest to o (smallest
    |s|), writing the crossing's barycentric weights (3,) (clamped at 0, renormalised);
    -1, weights untouched, when the line crosses none (Moller-Trumbore, scalar)."""
    best, best_s = -1, np.inf
    for t in candidates:
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        e1x, e1y, e1z = pts[b, 0] - pts[a, 0], pts[b, 1] - pts[a, 1], pts[b, 2] - pts[a, 2]
        e2x, e2y, e2z = pts[c, 0] - pts[a, 0], pts[c, 1] - pts[a, 1], pts[c, 2] - pts[a, 2]
        px, py, pz = n[1] * e2z - n[2] * e2y, n[2] * e2x - n[0] * e2z, n[0] * e2y - n[1] * e2x
        det = e1x * px + e1y * py + e1z * pz
        if abs(det) < 1e-30:
            continue
        tx, ty, tz = o[0] - pts[a, 0], o[1] - pts[a, 1], o[2] - pts[a, 2]
        u = (tx * px + ty * py + tz * pz) / det
        qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
        v = (n[0] * qx + n[1] * qy + n[2] * qz) / det
        tol = 1e-12
        if u < -tol or v < -tol or u + v > 1.0 + tol:
            continue
        dist = abs((e2x * qx + e2y * qy + e2z * qz) / det)
        if dist < best_s:
            best, best_s = t, dist
            wa, wb, wc = max(1.0 - u - v, 0.0), max(u, 0.0), max(v, 0.0)
            total = wa + wb + wc
            weights[0], weights[1], weights[2] = wa / total, wb / total, wc / total
    return best


@nb.njit(**JIT)
def _interpolated_normal(normals, tris, t, w, out):
    for d in range(3):
        out[d] = w[0] * normals[tris[t, 0], d] + w[1] * normals[tris[t, 1], d] + \
            w[2] * normals[tris[t, 2], d]
    norm = np.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
    for d in range(3):
        out[d] /= norm


@nb.njit(**JIT)
def point_under(rest, normals, tris, candidates, tip, nodes, weights, coarse_rest,
                coarse_tris, coarse_candidates, coarse_weights):
    """The contact point of `tip`: the point p of the rest surface whose interpolated
    normal line passes through the tip (tip = p + along n(p); the closest point, where a
    convex surface's closest point would jump from face to face under a vertex, started
    from and refined by a few casts along n). Writes its triangle's nodes of nonzero weight
    and their weights into nodes, weights (3,), and the weights where the same line crosses
    the coarse surface into coarse_weights (3,); returns (their count, along, n (3,), the
    coarse triangle, the sum of the squared weights)."""
    w = np.empty(3)
    t = contact_point(rest, tris, candidates, tip, w)
    normal = np.empty(3)
    trial = np.empty(3)
    for _ in range(4):
        _interpolated_normal(normals, tris, t, w, normal)
        got = cast_onto(rest, tris, candidates, tip, normal, trial)
        if got < 0:
            break
        change = abs(trial[0] - w[0]) + abs(trial[1] - w[1]) + abs(trial[2] - w[2]) \
            if got == t else 1.0
        t = got
        w[0], w[1], w[2] = trial[0], trial[1], trial[2]
        if change < 1e-13:
            break
    _interpolated_normal(normals, tris, t, w, normal)
    coarse = cast_onto(coarse_rest, coarse_tris, coarse_candidates, tip, normal,
                       coarse_weights)
    if coarse < 0:
        coarse = contact_point(coarse_rest, coarse_tris, coarse_candidates, tip,
                               coarse_weights)
    for k in range(3):   # a cast through a vertex of a curved mesh: the nodal press
        if w[k] < 1e-9:
            w[k] = 0.0
    total = w[0] + w[1] + w[2]
    for k in range(3):
        w[k] /= total
    count = 0
    point = np.zeros(3)
    squares = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    for k in range(3):
        if w[k] > 0.0:
            i = tris[t, k]
            nodes[count] = i
            weights[count] = w[k] * w[k] / squares
            count += 1
            for d in range(3):
                point[d] += w[k] * rest[i, d]
    along = (tip[0] - point[0]) * normal[0] + (tip[1] - point[1]) * normal[1] + \
        (tip[2] - point[2]) * normal[2]
    w2 = 0.0
    for k in range(count):
        w2 += weights[k] * weights[k]
    return count, along, normal, coarse, w2


CONTACT_MODELS = ('node', 'point')   # config.CONTACTS


def unchanged_scales(_rings, _x_over_l, _valence=None, node=None):
    """K'h/Kh and K'm/Km when no calibration is loaded: the constants stay as they are."""
    return 1.0, 1.0


@dataclass
class StepInfo:
    """What one haptic step did (for diagnostics and recording)."""

    contact: int = -1
    depth: float = 0.0
    rings: int = 0
    kh_scale: float = 1.0
    km_scale: float = 1.0
    event: str = ''
    cg_iterations: int = 0


@dataclass
class Counters:
    """Running counts of inputs dropped and events, for diagnostics."""

    steps: int = 0
    dropped_inputs: int = 0
    subdivisions: int = 0
    coarsenings: int = 0
    resets: int = 0
    jumps: int = 0
    reanchors: int = 0
    events: list = field(default_factory=list)


class _Config:
    """A cached configuration: its refinement, its own mesh state and stepper."""

    def __init__(self, refinement, h, method, scale_bound, active_tol):
        self.refinement = refinement
        self.mesh = refinement.mesh
        if len(refinement.area_nodes):
            # Pick sub-steps for the stiffest constants the table can ask for.
            refinement.scale_area(*scale_bound)
        self.stepper = Stepper(self.mesh, h, method=method, active_tol=active_tol)
        refinement.scale_area(1.0, 1.0)
        self.applied_scales = (1.0, 1.0)


class Simulator:
    """Owns the coarse mesh, the current configuration and the integrator.

    Parameters
    ----------
    coarse : Mesh
        The coarse tissue mesh at rest (constants included).
    h : float
        Haptic step [s].
    rings : int
        Rings subdivided around the contact node; 0 switches subdivision off.
    method : str
        Integrator: 'symplectic', 'implicit' or 'auto'.
    scales : callable
        (rings, x / L, valence of the contact node, node=contact node) -> (K'h / Kh,
        K'm / Km); the calibrated look-up table at run time.
    scale_bound : (float, float)
        Largest scales the table returns (used to choose stable sub-steps).
    switch_margin : float
        Hysteresis of a moving contact, as a fraction of L: the contact moves to another
        node once the tip is this much closer to it than to the current node.
    sleep_tol : float or None
        Sleeping threshold as a fraction of L (nodes that stay within it of rest, with all
        their neighbours, are left out of the step; `integrators.update_active`). None
        steps every node.
    sleep_min_nodes : int
        Sleeping is used from this many coarse nodes up; below, its bookkeeping costs more
        than it saves (about 7 us a step against a 5 us step on the 127-node patch).
    max_jump : float
        A tip that moved more than this in one step is dropped as bad input [m] (5 cm in
        1 ms is 50 m/s, far beyond a hand) ...
    max_speed : float
        ... unless the time since the last accepted pose allows it at this speed [m/s]:
        after a burst of lost poses the stylus is where the hand took it.
    reanchor_after : int
        A jump that this many poses in a row confirm (each within `max_jump` of the one
        before) is where the stylus now is (a re-homed device, a gap in a bag): the
        simulator re-anchors there. The contact is released (the mesh keeps its state and
        relaxes, no impulse), and a new contact starts only once the tip has been outside
        the tissue, so that a stylus re-appearing inside it does not grab it at depth.
    contact_range : float
        A contact starts only when the tip is within this many element sizes of the
        nearest rest node (and below the surface).
    contact_model : str
        'point': the point of the (subdivided) rest surface under the tip is
        held, shared by its triangle's nodes (`Stepper.step_point`), so the force stays
        continuous while the stylus slides (issue 17). 'node' (the default): the paper's
        nodal contact, the nearest node held on its normal line (a slide is felt as bumps
        where the nearest node changes).
    point_spread : float or callable
        The point contact's spread s(|w|^2, x / L) (`point_contact`; `point_spreads`
        calibrates it, `build_simulator` does so for a 'point' simulator unless one is
        given), or a fixed exponent gamma: s = (|w|^2)^(-gamma / 2).
    energy_limit : float or None
        Divergence guard [J]: above it the simulator resets to rest. Default: the energy
        of every node displaced by 10 element sizes, sum(Kh) (10 L)^2 / 2.
    """

    def __init__(self, coarse, *, h=1e-3, rings=2, method='auto', scales=unchanged_scales,
                 scale_bound=(1.0, 1.0), switch_margin=0.1, sleep_tol=1e-7,
                 sleep_min_nodes=1000, max_jump=0.05, max_speed=5.0, reanchor_after=3,
                 energy_limit=None, contact_range=1.0, contact_model='node',
                 point_spread=0.0):
        self.coarse = coarse
        self.h = float(h)
        self.rings = int(rings)
        self.method = method
        self.scales = scales
        self.scale_bound = scale_bound
        self.switch_margin = float(switch_margin)
        self.element_size = coarse.element_size()
        self.base_kh = float(coarse.node_kh[0])         # Kh [N/m] the area scales are of
        self.base_km = float(np.mean(coarse.edge_km))   # Km [N/m]
        self.active_tol = None if sleep_tol is None or coarse.n_nodes < sleep_min_nodes \
            else float(sleep_tol) * self.element_size
        # With rings = 0 no subdivision machinery is built at all (issue 8: leave out what a
        # scene does not need).
        self.topology = Topology(coarse.node_rest, coarse.tri_nodes) if self.rings else None
        self.coarse_normals = coarse.vertex_normals()
        offsets, _ = coarse.neighbours()
        self.valence = np.diff(offsets)
        self.max_jump = float(max_jump)
        self.max_speed = float(max_speed)
        self.reanchor_after = int(reanchor_after)
        self.contact_range = float(contact_range)
        self.energy_limit = energy_limit
        if contact_model not in CONTACT_MODELS:
            raise InputError(f'contact_model must be one of {CONTACT_MODELS}, '
                             f'got {contact_model!r}')
        self.contact_model = contact_model
        self.point_spread = point_spread if callable(point_spread) else \
            power_spread(float(point_spread))
        self._surfaces = {}      # contact node -> (candidate triangles, rest normals)
        self._weights = np.zeros(3)
        self._nodes3 = np.zeros(3, dtype=np.int64)
        self._coarse_weights = np.zeros(3)
        self._last_tip = None
        self._last_time = None
        self._jump = None        # (x, y, z, count): the place a run of jumped poses agrees on
        self._armed = True       # False after a re-anchor until the tip has been outside
        self._check_every = 16
        self._cache = {}
        self.counters = Counters()
        self.contact = -1
        self.info = StepInfo()
        self.config = self._config(-1)

    # -- configurations -------------------------------------------------------------------
    def _config(self, node):
        """The cached configuration for a contact at `node` (-1: coarse)."""
        cfg = self._cache.get(node)
        if cfg is None:
            if self.rings == 0:
                ref = identity_refinement(self.coarse)
            elif node < 0:
                ref = coarse_refinement(self.coarse, self.topology)
            else:
                ref = refine(self.coarse, self.topology,
                             self.topology.ring_triangles(node, self.rings))
            cfg = _Config(ref, self.h, self.method, self.scale_bound, self.active_tol)
            self._cache[node] = cfg
        return cfg

    def precompute(self, nodes=None):
        """Build the configurations of `nodes` (default all) ahead of contact."""
        for node in range(self.coarse.n_nodes) if nodes is None else nodes:
            cfg = self._config(int(node))
            if self.contact_model == 'point' and node >= 0:
                # The point contact's triangles too: none is searched out in the haptic loop.
                self._surface(int(node), cfg if self.rings else self._config(-1))

    def _switch(self, node):
        new = self._config(node if self.rings else -1)
        if new is not self.config:
            transfer_state(self.config.refinement, self.config.mesh, new.refinement, new.mesh)
            new.stepper.wake_all()
            self.config = new
        return new

    @property
    def mesh(self):
        """The current (possibly subdivided) mesh state."""
        return self.config.mesh

    @property
    def armed(self):
        """False after a re-anchor (or a reset from outside) until the tip has been outside
        the tissue: no contact can start meanwhile."""
        return self._armed

    # -- contact --------------------------------------------------------------------------
    def nearest_node(self, tip):
        """Coarse node whose rest position is nearest to `tip`, and its distance [m]."""
        node, dist, _ = nearest_rest_node(self.coarse.node_rest, tip, -1)
        return node, dist

    def depth_at(self, node, tip, *, coarse=False):
        """Penetration of `tip` below the rest surface at `node` (inward normal) [m].

        With `coarse`, measured from the coarse rest position: contact starts and ends by
        this one, so that the smoothed (Loop) rest position of a subdivided node, slightly
        below the coarse one on a curved surface, cannot make the contact chatter.
        """
        rest = (self.coarse if coarse else self.config.mesh).node_rest[node]
        n = self.coarse_normals[node]
        return (rest[0] - tip[0]) * n[0] + (rest[1] - tip[1]) * n[1] + (rest[2] - tip[2]) * n[2]

    def _update_contact(self, tip):
        event = ''
        node, dist, d_cur = nearest_rest_node(self.coarse.node_rest, tip, self.contact)
        if self.contact < 0 and not self._armed:
            # After a re-anchor: contact starts again only from outside the tissue.
            self._armed = self.depth_at(node, tip, coarse=True) <= 0.0 or \
                dist > self.contact_range * self.element_size
        elif self.contact < 0:
            # A contact starts near the surface only: a tip that appears deep inside or far
            # away (a first sample, a re-homed device) must not grab a node and fling it.
            if self.depth_at(node, tip, coarse=True) > 0.0 and \
                    dist <= self.contact_range * self.element_size:
                self.contact = node
                self._switch(node)
                event = 'subdivide' if self.rings else 'contact'
        else:
            if node != self.contact and d_cur - dist > self.switch_margin * self.element_size:
                self.contact = node
                self._switch(node)
                event = 'resubdivide' if self.rings else 'move'
            if self.depth_at(self.contact, tip, coarse=True) <= 0.0:
                self.contact = -1
                self._switch(-1)
                event = 'coarsen' if self.rings else 'release'
        if event in ('subdivide', 'resubdivide'):
            self.counters.subdivisions += 1
        elif event == 'coarsen':
            self.counters.coarsenings += 1
        return event

    # -- stepping -------------------------------------------------------------------------
    def _jumped(self, x, y, z, t):
        """True when (x, y, z) at time t [s] (None: one step after the last) is further
        from the last accepted tip than `max_jump`, or than `max_speed` allows since then."""
        last = self._last_tip
        if last is None:
            return False
        allowed = self.max_jump
        if t is not None and self._last_time is not None:
            allowed = max(allowed, self.max_speed * (t - self._last_time))
        return max(abs(x - last[0]), abs(y - last[1]), abs(z - last[2])) > allowed

    def _confirms_jump(self, x, y, z):
        """Count a jumped pose; True when `reanchor_after` in a row agree on one place."""
        j = self._jump
        if j is not None and max(abs(x - j[0]), abs(y - j[1]), abs(z - j[2])) <= self.max_jump:
            self._jump = (x, y, z, j[3] + 1)
        else:
            self._jump = (x, y, z, 1)
        return self._jump[3] >= self.reanchor_after

    def reanchor(self):
        """Take the next tip as where the stylus is: release the contact (state kept, no
        impulse) and start a new one only once the tip has been outside the tissue."""
        self._last_tip = None
        self._last_time = None
        self._jump = None
        self._armed = False
        if self.contact >= 0:
            self.contact = -1
            self._switch(-1)
            if self.rings:
                self.counters.coarsenings += 1
        self.counters.reanchors += 1

    def step(self, tip, t=None, *, reanchor=False):
        """Advance one haptic step for stylus tip position `tip` (3,) [m].

        `t` is the pose's time [s] (its stamp), used to tell a burst of lost poses from a
        jump; None counts one step since the last. `reanchor` re-anchors at `tip` first
        (a replay repeating a recorded re-anchor).

        Returns the reaction force on the stylus (3,) [N], or None when the input was
        dropped (non-finite, wrong shape, or a jump: see `max_jump`, `max_speed`): the state
        does not move and nothing should be sent, so that the device's own stale-input ramp
        takes the force down if good input does not resume. Counted in `counters`. A jump
        that `reanchor_after` poses confirm re-anchors (event 'reanchor'), so a session
        always goes on.
        """
        accepted = self._accept(tip, t, reanchor)
        if accepted is None:
            return None
        tip, reanchor = accepted
        event = self._update_contact(tip)
        if reanchor:
            event = 'reanchor'
        info = StepInfo(contact=self.contact, event=event,
                        rings=self.rings if self.contact >= 0 else 0)
        cfg = self.config
        force = self._contact_step(cfg, info, tip) if self.contact >= 0 else \
            cfg.stepper.step(-1)
        info.cg_iterations = cfg.stepper.last_cg_iterations
        self.counters.steps += 1
        if event:
            self.counters.events.append((self.counters.steps, event, self.contact))
        if not (math.isfinite(force[0]) and math.isfinite(force[1])
                and math.isfinite(force[2])) or (
                self.counters.steps % self._check_every == 0 and self.diverged()):
            self.reset()
            self.counters.resets += 1
            info.event = 'reset'
            force = np.zeros(3)
        self.info = info
        return force

    def _accept(self, tip, t, reanchor):
        """The input checks of `step`: (tip as a float array, whether it re-anchors), or
        None for a dropped input (counted)."""
        # Checks on plain floats: numpy's per-call overhead on 3-vectors was a third of the
        # step's own time (the step's cost after a sleep grows with what it touches).
        tip = np.asarray(tip, dtype=np.float64)
        if tip.shape != (3,):
            self.counters.dropped_inputs += 1
            return None
        x, y, z = float(tip[0]), float(tip[1]), float(tip[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.counters.dropped_inputs += 1
            return None
        if reanchor:
            self.reanchor()
        elif self._jumped(x, y, z, t):
            if not self._confirms_jump(x, y, z):
                self.counters.dropped_inputs += 1
                self.counters.jumps += 1
                return None
            self.reanchor()
            reanchor = True
        self._jump = None
        self._last_tip = (x, y, z)
        self._last_time = t
        return tip, reanchor

    def _surface(self, node, cfg):
        """Where a point contact at coarse `node` can lie: (the triangles of the
        configuration's mesh, then of the coarse mesh, with a vertex within the longest
        coarse edge at `node`; the configuration's rest normals)."""
        got = self._surfaces.get(node)
        if got is None:
            if getattr(cfg, 'normals', None) is None:
                cfg.normals = cfg.mesh.vertex_normals()
            edges = self.coarse.edge_nodes
            at = (edges[:, 0] == node) | (edges[:, 1] == node)
            reach = float(self.coarse.edge_rest_length[at].max()) * (1.0 + 1e-9)
            centre = self.coarse.node_rest[node]
            tris = [np.nonzero((np.linalg.norm(m.node_rest - centre, axis=1) <= reach)[
                m.tri_nodes].any(axis=1))[0].astype(np.int64) for m in (cfg.mesh, self.coarse)]
            got = (tris[0], tris[1], cfg.normals)
            self._surfaces[node] = got
        return got

    def _scale_area(self, cfg, info, coarse=-1):
        """The table's K'h, K'm for the contact's depth onto the subdivided area. With `tip`
        (the point contact): the coarse nodes' own scales, weighted by where the tip's point
        lies in its coarse triangle, so that two configurations that hand the contact over
        use the same constants (a node's valence and factor change them by some %)."""
        if not self.rings:
            return
        x = info.depth / self.element_size
        if coarse < 0:
            scales = self.scales(self.rings, x, int(self.valence[self.contact]),
                                 node=self.contact)
        else:
            kh = km = 0.0
            for w, c in zip(self._coarse_weights.tolist(), self.coarse.tri_nodes[coarse]):
                if w > 0.0:
                    a, b = self.scales(self.rings, x, int(self.valence[c]), node=int(c))
                    kh += w * a
                    km += w * b
            scales = (kh, km)
        info.kh_scale, info.km_scale = scales
        if scales != cfg.applied_scales:
            cfg.refinement.scale_area(*scales)
            cfg.applied_scales = scales

    def _point_step(self, cfg, info, tip):
        """One step holding the surface point under `tip` (contact_model 'point')."""
        tris, coarse_tris, normals = self._surface(self.contact, cfg)
        count, along, normal, coarse, w2 = point_under(
            cfg.mesh.node_rest, normals, cfg.mesh.tri_nodes, tris, tip, self._nodes3,
            self._weights, self.coarse.node_rest, self.coarse.tri_nodes, coarse_tris,
            self._coarse_weights)
        nodes, weights = self._nodes3[:count], self._weights[:count]
        info.depth = max(0.0, -along)
        self._scale_area(cfg, info, coarse)
        spread = self.point_spread(w2, info.depth / self.element_size)
        # Held at the depth under the tip, never above rest: between the coarse tangent
        # plane (which ends the contact) and a convex surface the point is not pulled out.
        force = cfg.stepper.step_point(nodes, weights,
                                       normal * (-spread * info.depth))
        pull = force[0] * normal[0] + force[1] * normal[1] + force[2] * normal[2]
        if pull < 0.0:
            force = force - pull * normal
        return force

    def _contact_step(self, cfg, info, tip):
        """One step holding the contact under `tip`; fills `info`; the force [N]."""
        if self.contact_model == 'point':
            return self._point_step(cfg, info, np.asarray(tip, dtype=np.float64))
        info.depth = max(0.0, self.depth_at(self.contact, tip))
        self._scale_area(cfg, info)
        # The held node goes to the tip's projection on its normal line (frictionless point
        # contact): holding it at the tip itself would drag it sideways by up to L / sqrt(3)
        # when the contact starts off-centre.
        x, y, z = float(tip[0]), float(tip[1]), float(tip[2])
        rest = cfg.mesh.node_rest[self.contact]
        normal = self.coarse_normals[self.contact]
        rx, ry, rz = float(rest[0]), float(rest[1]), float(rest[2])
        nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
        along = (x - rx) * nx + (y - ry) * ny + (z - rz) * nz
        target = np.array((rx + along * nx, ry + along * ny, rz + along * nz))
        force = cfg.stepper.step(self.contact, target)
        # Unilateral point contact: the tissue pushes the stylus out, it never pulls it in
        # (between the coarse and the smoothed rest surface the node sits above rest).
        pull = float(force[0]) * nx + float(force[1]) * ny + float(force[2]) * nz
        if pull < 0.0:
            force = force - pull * normal
        return force

    def diverged(self):
        """True when the state is non-finite or its energy passed the limit."""
        mesh = self.config.mesh
        if not np.isfinite(mesh.node_pos).all() or not np.isfinite(mesh.node_vel).all():
            return True
        limit = self.energy_limit
        if limit is None:
            limit = 0.5 * float(self.coarse.node_kh.sum()) * (10 * self.element_size) ** 2
        u, t = self.energy()
        return not u + t <= limit

    def reset(self, *, from_outside=False):
        """Back to the coarse mesh at rest, no contact. With `from_outside` a new contact
        starts only once the tip has been outside the tissue (a reset asked for while the
        stylus presses must not grab the tissue again at depth)."""
        self.contact = -1
        self._last_tip = None
        self._last_time = None
        self._jump = None
        self._armed = not from_outside
        self.config = self._config(-1)
        for cfg in self._cache.values():
            cfg.mesh.node_pos[:] = cfg.mesh.node_rest
            cfg.mesh.node_vel[:] = 0.0
            cfg.stepper.wake_all()

    def energy(self):
        """(potential, kinetic) energy of the current state [J]."""
        return mesh_energy(self.config.mesh)

    def warm_up(self, *, precompute_up_to=2000):
        """Compile (or load from cache) every kernel a session runs and build the contact
        configurations (all of them up to `precompute_up_to` coarse nodes), so that the
        first contact never stalls the haptic loop; then back to rest with zero counters."""
        if self.coarse.n_nodes <= precompute_up_to:
            self.precompute()
        node = int(np.argmax(self.coarse.node_rest[:, 2]))
        tip = self.coarse.node_rest[node] - 1e-4 * self.coarse_normals[node]
        for target in (tip, tip + 1e-3 * self.coarse_normals[node]):
            for _ in range(3):
                self.step(target)
                self.energy()  # recorded with every step when recording
        self.reset()
        self.counters = Counters()

    def missing_node_factors(self):
        """The ring counts the table has node factors for, when it has some but not for
        this simulator's rings (away from the calibrated nodes the force may then be off by
        1-7%, docs/calibration.md); None when nothing is missing."""
        factors = getattr(self.scales, 'by_node', None)
        if self.rings and factors is not None and self.rings not in factors:
            return sorted(factors)
        return None


class StampGate:
    """Poses in stamp order: a stamp not after the last admitted one, or (with `max_age_ns`
    > 0) older than that when it arrives, is refused and counted in `refused`.

    Absolute age needs the two hosts' clocks in sync (chrony/PTP), so it is off by default;
    out-of-order and repeated stamps are always refused (never integrated).
    """

    def __init__(self, max_age_ns=0):
        self.max_age_ns = int(max_age_ns)
        self.last = -1
        self.refused = 0

    def admit(self, stamp_ns, now_ns=0):
        """True for a pose to step; `now_ns` is read only when `max_age_ns` is set."""
        if stamp_ns <= self.last or (self.max_age_ns and now_ns - stamp_ns > self.max_age_ns):
            self.refused += 1
            return False
        self.last = stamp_ns
        return True


def build_simulator(scene, tissue, *, rings=None, method=None, **kwargs):
    """A Simulator for a loaded Scene and Tissue, with the tissue's table for the scene.

    Raises config.ConfigError (naming the tissue file and key) when subdivision is on and
    the tissue has no table for this scene or ring count.
    """
    from hapticsub_ros.core.config import ConfigError
    from hapticsub_ros.core.lut import LookupTable

    coarse = scene.build_mesh(tissue)
    rings = scene.rings if rings is None else int(rings)
    scales, bound = unchanged_scales, (1.0, 1.0)
    if rings:
        lut = LookupTable.for_scene(tissue, scene.name)
        if rings not in lut.rings:
            raise ConfigError(f"{tissue.path}: key 'lut.{scene.name}.ring{rings}_kh_scale' is "
                              f'missing (the scene asks for {rings} rings)')
        lut.check_mesh(coarse)
        scales, bound = lut, lut.bound(rings)

    def make(contact_model='node', point_spread=0.0):
        return Simulator(coarse, h=scene.time_step, rings=rings,
                         method=scene.integrator if method is None else method,
                         scales=scales, scale_bound=bound, **dict(
                             kwargs, contact_model=contact_model,
                             point_spread=point_spread))
    model = kwargs.pop('contact_model', None) or scene.contact
    spread = kwargs.pop('point_spread', None)
    if model == 'point' and spread is None:
        from hapticsub_ros.core.point_contact import point_spreads
        method_used = scene.integrator if method is None else method
        # Everything the calibrated press depends on, the whole table included.
        key = (coarse.fingerprint(), tissue.home_stiffness, tissue.mesh_stiffness,
               tissue.node_mass, tissue.damping, rings, method_used, scene.time_step,
               scene.contact_node, bound, repr(sorted(kwargs.items())),
               hashlib.sha256(pickle.dumps(getattr(scales, 'table', None))).hexdigest())
        spread = _SPREADS.get(key)
        if spread is None:   # calibrated once a process (1-2 s)
            spread = _SPREADS[key] = point_spreads(make, scene.contact_node)
    return make(model, 0.0 if spread is None else spread)


_SPREADS = {}   # build_simulator's calibrated point-contact spreads, by what sets them
