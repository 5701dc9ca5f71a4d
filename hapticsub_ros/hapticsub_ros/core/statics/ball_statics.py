"""Static equilibrium of a mesh pressed by a frictionless ball (core/contact/ball.py's tool): the
ball's force curve and the calibration of its subdivided area.

The ball of radius R is fixed at centre c; the tissue is kept out of it by a penalty: the
total energy is the springs' U(x) (statics) plus kappa/2 sum_i max(0, R - |x_i - c|)^2.
Every node inside the ball is pushed out along u_i = (x_i - c) / |x_i - c| with
kappa (R - |x_i - c|), free to slide (no tangential term: frictionless), and released where
it is outside (unilateral). The force on the ball is the sum of those pushes, reversed. A
node's penetration is its push / kappa; with kappa = KAPPA_FACTOR times the stiffest spring
constant it is a millionth of what that spring's stretch is, and so is the force's error
against the exact constraint (the simulator's, core/step/held.py).

Newton's method on the full Hessian (the springs' from statics.HessianPattern, the
penalty's 3x3 block kappa [u u^T - (gap / d) (I - u u^T)] on each node inside), with a
backtracking line search on the energy; where a step is no descent (compressed springs, a
node deep inside from a far start) the positive semi-definite parts of both are used. Every node is free (the ball holds none), so H is positive
definite with the home springs wherever the clamped form is taken. The stopping rule is
statics' (FORCE_RTOL of the largest force present, at least FLOOR_FACTOR round-off floors),
the penalty's floor kappa eps (R + |c|) added to the springs'.
"""
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hapticsub_ros.core.statics.press_problems import solve_monotone, continued
from hapticsub_ros.core.springs import internal_forces, potential, stopping_measures_of
from hapticsub_ros.core.statics.statics import FLOOR_FACTOR, FORCE_RTOL, HessianPattern, StaticsError

#: kappa = KAPPA_FACTOR * (largest Kh + largest Km) [N/m].
KAPPA_FACTOR = 1e6
MAX_ITER = 100


class _Ball:
    """The penalty of one ball: energy, gradient and Hessian blocks at positions."""

    def __init__(self, centre, radius, kappa, skip=None):
        self.centre, self.radius, self.kappa = np.asarray(centre, float), float(radius), kappa
        self.skip = skip       # a node held elsewhere (the pinned contact node): never pushed

    def terms(self, pos, model=None):
        """(inside nodes, their unit directions u, their gaps R - d, distances d); with
        `model` (node ids) those nodes too, outside or not (their gaps then < 0: the
        penalty's quadratic model continued outside, for the Newton step's active set)."""
        off = pos - self.centre
        dist = np.sqrt(np.einsum('ij,ij->i', off, off))
        inside = dist < self.radius
        if model is not None:
            inside[model] = True
        if self.skip is not None:
            inside[self.skip] = False
        inside = np.flatnonzero(inside)
        # (a node at the centre itself has no direction to go: no push, not a NaN)
        d = np.maximum(dist[inside], 1e-12 * self.radius)
        return inside, off[inside] / d[:, None], self.radius - d, d

    def energy(self, pos):
        _, _, gap, _ = self.terms(pos)
        return 0.5 * self.kappa * float(gap @ gap)

    def push(self, pos, model=None):
        """(N, 3) the ball's force on every node [N] (outward, kappa gap u)."""
        inside, u, gap, _ = self.terms(pos, model)
        out = np.zeros_like(pos)
        out[inside] = (self.kappa * gap)[:, None] * u
        return out

    def hessian(self, pos, n, clamp=False, model=None):
        """(3n, 3n) sparse Hessian of the penalty (`clamp`: its positive semi-definite
        part kappa u u^T only, without the sphere's curvature term)."""
        inside, u, gap, d = self.terms(pos, model)
        uu = np.einsum('ia,ib->iab', u, u)
        blocks = self.kappa * uu if clamp else \
            self.kappa * (uu - (gap / d)[:, None, None] * (np.eye(3) - uu))
        rows = (3 * inside[:, None, None] + np.arange(3)[None, :, None]).repeat(3, axis=2)
        cols = (3 * inside[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1)
        return sp.csc_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())),
                             shape=(3 * n, 3 * n))

    def floor(self):
        """Round-off floor of a push [N]: kappa eps (R + |c|)."""
        return self.kappa * np.finfo(np.float64).eps * (self.radius +
                                                         float(np.abs(self.centre).max()))


def solve_ball(mesh, centre, radius, x0, *, kappa, pin=None, pattern=None,
               max_iter=MAX_ITER):
    """Equilibrium (N, 3) [m] of `mesh` with a ball of `radius` [m] at `centre`, Newton from
    `x0` (`pin`: a node held where `x0` has it, on the ball's surface); and the force on the
    ball (3,) [N]: the pushes reversed, plus the springs' force on the pinned node. Raises
    StaticsError when it does not converge."""
    n = mesh.n_nodes
    free = np.ones(n, dtype=bool)
    if pin is not None:
        free[pin] = False
    dof = np.repeat(free, 3)
    if pattern is None or not np.array_equal(pattern.dof, dof):
        pattern = HessianPattern(mesh, dof)
    ball = _Ball(centre, radius, kappa, skip=pin)
    pos = np.array(x0, dtype=np.float64)

    def state(p):
        force = internal_forces(mesh, p, damping=False) + ball.push(p)
        return potential(mesh, p) + ball.energy(p), force.ravel()[dof]

    def on_ball(p):
        out = -ball.push(p).sum(axis=0)
        if pin is not None:
            out += internal_forces(mesh, p, damping=False)[pin]
        return out

    energy, force = state(pos)
    for _ in range(max_iter):
        floor, scale = stopping_measures_of(mesh, pos)
        tol = max(FORCE_RTOL * scale, FLOOR_FACTOR * (floor + ball.floor()))
        residual = float(np.abs(force).max())
        if residual <= tol:
            return pos, on_ball(pos)
        moved = None
        for clamp, rounds in ((False, 8), (False, 1), (True, 8), (True, 1)):
            step = _active_set_step(mesh, ball, pattern, pos, dof, clamp, rounds)
            if step is None or not step @ force > 0.0:
                continue
            moved = _line_search(state, pos, dof, energy, force, residual, step)
            if moved is not None:
                break
        if moved is None:
            if residual <= 1e4 * (floor + ball.floor()):
                return pos, on_ball(pos)
            raise StaticsError(f'ball press: no step lowers the energy (force imbalance '
                               f'{residual:.3e} N > tolerance {tol:.3e} N)')
        pos, energy, force = moved
    raise StaticsError(f'ball press: no equilibrium after {max_iter} Newton iterations')


def _active_set_step(mesh, ball, pattern, pos, dof, clamp, rounds=8):
    """The Newton step on the free coordinates with the penalty's active set predicted
    (semi-smooth Newton): the nodes inside at `pos`, and every node the step would take
    inside, its penalty continued as a quadratic model (their pull towards the surface
    included), until the step takes no new node inside; None where H is singular."""
    n = mesh.n_nodes
    model = np.zeros(n, dtype=bool)
    springs = pattern.matrix(mesh, pos, clamp=clamp)
    f_int = internal_forces(mesh, pos, damping=False)
    step = None
    for _ in range(rounds):
        ids = np.flatnonzero(model)
        hess = springs + ball.hessian(pos, n, clamp, ids)[dof][:, dof]
        rhs = (f_int + ball.push(pos, ids)).ravel()[dof]
        try:
            step = spla.spsolve(hess.tocsc(), rhs)
        except RuntimeError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        trial = pos.copy()
        trial.reshape(-1)[dof] += step
        new = np.linalg.norm(trial - ball.centre, axis=1) < ball.radius
        if not (new & ~model).any():
            break
        model |= new
    return step


def _line_search(state, pos, dof, energy, force, residual, step):
    """(positions, energy, force) after the longest of step, step/2, ... that lowers the
    energy (Armijo), or, where the energies agree to rounding, the force imbalance; None."""
    slope = -float(step @ force)
    alpha = 1.0
    eps = np.finfo(np.float64).eps
    while alpha >= 1e-8:
        trial = pos.copy()
        trial.reshape(-1)[dof] += alpha * step
        e, f = state(trial)
        if abs(e - energy) <= 64.0 * eps * (abs(e) + abs(energy)):
            if float(np.abs(f).max()) < residual:
                return trial, e, f
        elif e - energy <= 1e-4 * alpha * slope:
            return trial, e, f
        alpha *= 0.5
    return None


class BallPress:
    """A ball pressing one mesh along a direction, at depths [m] below a rest point, with
    warm-started solves (continuation along the depths solved).

    The ball's lowest point is at `point + depth * direction` (direction: the unit inward
    normal at the coarse contact node; point: its coarse rest position), its centre R above.
    The node `pin` (the contact node) is held at that lowest point: the calibration's
    press is the point press of the contact node with every other node kept out of the
    ball. It reduces to the paper's point press for a ball smaller than an element, and,
    pressed along a symmetry axis, to the free ball (which holds the node there by
    symmetry); unlike the free ball it has one branch at every depth: a free ball smaller
    than the elements around it slips off its node once pressed past about its radius
    (a node pushed by a convex obstacle is unstable once its push / R exceeds its springs'
    tangential stiffness) and the force would follow the slip, not the tissue.

    Parameters
    ----------
    mesh : Mesh
        At rest; its constants may be changed between solves (`set_constants` on an area).
    point, direction : (3,) arrays [m], unit
    radius : float [m]
    pin : int or None
        The node held at the ball's lowest point (None: the free ball).
    kappa : float, optional
        The penalty [N/m] (default KAPPA_FACTOR times the mesh's stiffest constants as
        built: fixed for the problem, whatever the constants are set to later).
    """

    def __init__(self, mesh, point, direction, radius, *, pin=None, kappa=None):
        self.mesh = mesh
        self.point = np.asarray(point, dtype=np.float64)
        self.direction = np.asarray(direction, dtype=np.float64)
        self.radius = float(radius)
        self.pin = None if pin is None else int(pin)
        self.kappa = float(kappa) if kappa is not None else KAPPA_FACTOR * (
            float(mesh.node_kh.max()) + float(mesh.edge_km.max()))
        free = np.ones(mesh.n_nodes, dtype=bool)
        if self.pin is not None:
            free[self.pin] = False
        self.pattern = HessianPattern(mesh, np.repeat(free, 3))
        self._solved = {}      # depth -> equilibrium (the last one found there)
        self.solves = 0

    def centre(self, depth):
        """The ball's centre at `depth` [m]."""
        return self.point + (depth - self.radius) * self.direction

    def _start(self, depth):
        """A copy of `press_problems.continued`'s start from the depths solved, else
        rest."""
        start = continued(self.mesh.node_rest, depth, self._solved)
        return self.mesh.node_rest.copy() if start is None else start.copy()

    def _solve_at(self, depth, start):
        if self.pin is not None:
            start[self.pin] = self.point + depth * self.direction
        return solve_ball(self.mesh, self.centre(depth), self.radius, start,
                          kappa=self.kappa, pin=self.pin, pattern=self.pattern)

    def solve(self, depth):
        """(equilibrium (N, 3) [m], force on the ball (3,) [N]) at `depth` [m]."""
        try:
            pos, force = self._solve_at(depth, self._start(depth))
        except StaticsError:
            # Far from any solved depth: come down in steps from rest.
            pos = self.mesh.node_rest.copy()
            for frac in (0.25, 0.5, 0.75, 1.0):
                pos, force = self._solve_at(frac * depth, pos)
        self._solved[round(depth, 15)] = pos
        self.solves += 1
        return pos, force

    def force(self, depth):
        """The force's magnitude on the ball at `depth` [N]."""
        return float(np.linalg.norm(self.solve(depth)[1]))


class BallAreaPress(BallPress):
    """The ball's press on a locally subdivided mesh, with the area's constants as the
    unknown (the ball's counterpart of press_problems.AreaProblem: Brent's search on the
    scale, each trial a warm-started ball solve)."""

    def __init__(self, refinement, point, direction, radius, kh, km, *, pin, kappa):
        super().__init__(refinement.mesh, point, direction, radius, pin=pin, kappa=kappa)
        self.refinement, self.kh, self.km = refinement, kh, km

    def set_constants(self, kh_area, km_area):
        """K'h on the area's nodes and K'm on its edges [N/m]."""
        self.refinement.scale_area(kh_area / self.kh, km_area / self.km)

    def force_with(self, depth, kh_area, km_area):
        """Force magnitude [N] at `depth` with K'h = kh_area, K'm = km_area."""
        self.set_constants(kh_area, km_area)
        return self.force(depth)

    def find(self, depth, target, law, guess, *, low, high):
        """The scale s of `law` (press_newton.AreaLaw) at which the press to `depth` needs
        `target` [N] (press_problems.NoSolution when none in [low, high])."""
        def force(s):
            kh_scale, km_scale = law.scales(s)
            return self.force_with(depth, kh_scale * self.kh, km_scale * self.km)
        s = solve_monotone(force, target, guess, low=low, high=high)
        force(s)        # leave the constants and the warm start at the root
        return s
