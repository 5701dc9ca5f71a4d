"""Static equilibrium of the mass-spring model (the calibration's force measurement).

Damped Newton's method (a Levenberg-Marquardt trust region) on the total potential energy
U(x) = sum_i Kh_i |x_i - x0_i|^2 / 2 + sum_e Km_e (l_e - r_e)^2 / 2, with some nodes held at
prescribed positions. The Hessian is assembled sparse (scipy.sparse) from the per-edge
blocks of `springs.edge_stiffness`; forces, energy and the reaction come from `springs`
(one definition each, shared with the integrators; `node_force` is re-exported here). The
stopping rule is relative to the forces present and never below the round-off floor of the
force sums, so that a solve converges on every machine, whatever its rounding.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.springs import edge_stiffness, home_blocks, internal_forces, \
    node_force, potential, \
    stopping_measures_of


class StaticsError(HapticsubError, RuntimeError):
    """The equilibrium solver did not converge (the message says why)."""


@dataclass
class StaticResult:
    """Outcome of `solve_static`.

    Attributes
    ----------
    pos : (N, 3) float64
        Equilibrium positions [m].
    iterations : int
        Newton iterations taken.
    residual : float
        Largest force imbalance on a free node at the end [N].
    tolerance : float
        The imbalance it was held to [N]: the relative rule on the forces present, or a
        multiple of the round-off floor where that is larger.
    floor : float
        Estimated round-off floor of the imbalance at the end [N] (`residual_floor`).
    """

    pos: np.ndarray
    iterations: int
    residual: float
    tolerance: float = 0.0
    floor: float = 0.0


# Stopping rule of `solve_static`: converged when the force imbalance is below
# FORCE_RTOL times the largest spring force present, or FLOOR_FACTOR round-off floors where
# that is larger. The floor estimate is an upper bound of the rounding of one force sum; the
# imbalances reached on two machines differ by a few units of it, never by a hundred.
FORCE_RTOL = 1e-10
FLOOR_FACTOR = 100.0
# A Newton step that cannot lower the imbalance any more, within this many floors, is a
# solve that has reached the floor (a success); above it, the solve failed.
STAGNATION_FACTOR = 1e4


def residual_floor(mesh, pos):
    """Round-off floor of a node's force imbalance at `pos` [N].

    A node's force adds -Kh (x - x0) and one Km (l - r) u per edge. Each term is computed
    from coordinates of size |x| and lengths l and r, so it carries an error of order
    eps Kh (|x| + |x0|) or eps Km (l + r), however small the force itself is: the sum cannot
    be resolved more finely than eps times the sum of those magnitudes (the largest over the
    nodes is returned). How close a machine gets to it depends on its rounding (FMA, vector
    width, the compiler's order of the sums), so no stopping rule may sit on it.
    """
    return stopping_measures_of(mesh, pos)[0]


def force_scale(mesh, pos):
    """The largest spring force present at `pos` [N]: Kh |x - x0| over the home springs and
    Km |l - r| over the mesh springs (what the relative stopping rule is taken of)."""
    return stopping_measures_of(mesh, pos)[1]


class HessianPattern:
    """The sparsity of a mesh's Hessian on its free coordinates, built once per topology
    and held set, so that assembling at new positions is one bincount into a CSC matrix
    (a tenth of building it from triplets each Newton iteration).

    Parameters
    ----------
    mesh : Mesh
        Its edges fix the pattern (its positions and constants are read per call).
    dof : (3N,) bool
        The free coordinates.
    """

    def __init__(self, mesh, dof):
        self.dof = np.asarray(dof, dtype=bool)
        i, j = mesh.edge_nodes[:, 0].astype(np.int64), mesh.edge_nodes[:, 1].astype(np.int64)
        r3 = np.arange(3)
        rows, cols = [], []
        for p, q in ((i, i), (j, j), (i, j), (j, i)):
            rows.append((3 * p[:, None, None] + r3[None, :, None]).repeat(3, axis=2).ravel())
            cols.append((3 * q[:, None, None] + r3[None, None, :]).repeat(3, axis=1).ravel())
        # Each node's home-spring block (Kh I; a stiffening law's c I + w u u^T): slots
        # its edges' (i, i) blocks have already, its entries added after theirs.
        n = np.arange(mesh.n_nodes)
        rows.append((3 * n[:, None, None] + r3[None, :, None]).repeat(3, axis=2).ravel())
        cols.append((3 * n[:, None, None] + r3[None, None, :]).repeat(3, axis=1).ravel())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self.keep = self.dof[rows] & self.dof[cols]
        free_index = np.cumsum(self.dof) - 1
        n_free = int(self.dof.sum())
        key = free_index[cols[self.keep]] * n_free + free_index[rows[self.keep]]
        unique, self.slot = np.unique(key, return_inverse=True)
        self.indices = (unique % n_free).astype(np.int32)
        self.indptr = np.searchsorted(unique // n_free, np.arange(n_free + 1)).astype(np.int32)
        self.shape = (n_free, n_free)
        self.n_edges = len(i)

    def matrix(self, mesh, pos, *, clamp=False):
        """(n_free, n_free) CSC Hessian of U at `pos` [N/m] (`clamp`: transverse parts of
        compressed springs floored at 0, positive semi-definite)."""
        a, g = np.zeros(self.n_edges), np.zeros(self.n_edges)
        d = np.zeros((self.n_edges, 3))
        edge_stiffness(mesh.model(), pos, clamp, a, g, d)
        blocks = (a[:, None, None] * np.eye(3)
                  + g[:, None, None] * d[:, :, None] * d[:, None, :]).ravel()
        home = np.empty((mesh.n_nodes, 3, 3))
        home_blocks(pos, mesh.node_rest, mesh.node_kh, float(mesh.law.home_b), home)
        values = np.concatenate([blocks, blocks, -blocks, -blocks, home.ravel()])
        data = np.bincount(self.slot, values[self.keep], minlength=len(self.indices))
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


def solve_static(mesh, fixed, fixed_pos, *, x0=None, rtol=FORCE_RTOL, force_tol=None,
                 max_iter=300, pattern=None):
    """Equilibrium positions with nodes `fixed` held at `fixed_pos`.

    Each iteration takes a Newton step on the exact Hessian H, damped Levenberg-Marquardt
    style: (H + mu G) d = -g with G the Gershgorin row sums of |H| (positive definite for
    mu >= 1); mu follows the ratio of the actual to the predicted energy decrease (a trust
    region), so the step follows negative curvature where the energy is not convex
    (compressed springs, a buckling membrane) and is Newton's own, converging
    quadratically, where the model is good. Where it is not (the damping was needed, or the
    model predicted the decrease badly), a step on the clamped, positive semi-definite
    Hessian with a backtracking line search is tried too and the lower energy wins: in a
    long buckling valley that step makes the progress the trust region cannot. Close to the
    solution the energy is flat to rounding and steps are judged by the force imbalance.

    Parameters
    ----------
    mesh : Mesh
        Topology, rest geometry and constants (its state is not changed).
    fixed : sequence of int
        Held nodes.
    fixed_pos : (len(fixed), 3) array
        Their positions [m].
    x0 : (N, 3) array, optional
        Initial guess (default: rest positions, with the fixed nodes placed).
    rtol : float
        Convergence when every free node's force imbalance is below `rtol` times the largest
        spring force present (`force_scale`) ...
    force_tol : float, optional
        ... or below this absolute imbalance [N] when given. Either is raised to
        FLOOR_FACTOR round-off floors (`residual_floor`) where it would lie below them.
    pattern : HessianPattern, optional
        Of this mesh and held set, kept by a caller that solves them again (built here
        otherwise).

    Raises
    ------
    StaticsError
        When no step lowers the energy or the force imbalance any more above the round-off
        floor, or after `max_iter` iterations; the message gives the imbalance, the
        tolerance and the floor.
    """
    fixed = np.atleast_1d(np.asarray(fixed, dtype=np.int64))
    pos = (mesh.node_rest if x0 is None else np.asarray(x0)).astype(np.float64).copy()
    pos[fixed] = np.asarray(fixed_pos, dtype=np.float64).reshape(-1, 3)
    free = np.ones(mesh.n_nodes, dtype=bool)
    free[fixed] = False
    dof = np.repeat(free, 3)
    if pattern is None or not np.array_equal(pattern.dof, dof):
        pattern = HessianPattern(mesh, dof)
    state = _State(mesh, pos, dof)
    mu = 0.0
    for it in range(max_iter + 1):
        floor = residual_floor(mesh, state.pos)
        wanted = rtol * force_scale(mesh, state.pos) if force_tol is None else float(force_tol)
        tol = max(wanted, FLOOR_FACTOR * floor)
        if state.residual <= tol:
            return StaticResult(state.pos, it, state.residual, tol, floor)
        if it == max_iter:
            break
        exact, rho, mu_used, mu = _damped_newton(mesh, state, mu, pattern)
        steps = [exact] if exact is not None else []
        if exact is None or mu_used > 0.0 or rho < 0.5:
            clamped = _clamped_newton(mesh, state, pattern)
            steps += [clamped] if clamped is not None else []
        if not steps:
            if state.residual <= STAGNATION_FACTOR * floor:
                return StaticResult(state.pos, it, state.residual, tol, floor)
            raise StaticsError(f'no step lowers the energy or the force imbalance at Newton '
                               f'iteration {it} (force imbalance {state.residual:.3e} N > '
                               f'tolerance {tol:.3e} N; round-off floor {floor:.3e} N)')
        # The lower energy wins; where rounding cannot tell the energies apart, the lower
        # force imbalance.
        flat = all(state.flat(s) for s in steps)
        state = min(steps, key=(lambda s: s.residual) if flat else (lambda s: s.energy))
    raise StaticsError(f'no equilibrium after {max_iter} Newton iterations (force imbalance '
                       f'{state.residual:.3e} N > tolerance {tol:.3e} N; round-off floor '
                       f'{floor:.3e} N)')


class _State:
    """Positions of a solve with their energy, free-node gradient and imbalance."""

    def __init__(self, mesh, pos, dof):
        self.pos = pos
        self.dof = dof
        self.energy = potential(mesh, pos)
        self.grad = -internal_forces(mesh, pos, damping=False).ravel()[dof]
        self.residual = float(np.abs(self.grad).max()) if self.grad.size else 0.0

    def moved(self, mesh, step):
        """The state after adding `step` to the free coordinates."""
        pos = self.pos.copy()
        pos.reshape(-1)[self.dof] += step
        return _State(mesh, pos, self.dof)

    def flat(self, other):
        """True when the energy cannot tell `other` from this state (rounding)."""
        eps = np.finfo(np.float64).eps
        return abs(other.energy - self.energy) <= 64.0 * eps * (abs(self.energy)
                                                                 + abs(other.energy))

    def better(self, other, predicted):
        """True when `other` is an acceptable step: enough energy decrease against the
        `predicted` one [J], or, where that is below rounding, a lower force imbalance."""
        if self.flat(other):
            return other.residual < self.residual
        return other.energy - self.energy <= 0.1 * predicted


def _solve(matrix, rhs):
    try:
        d = spla.spsolve(matrix.tocsc(), rhs)
    except RuntimeError:  # singular
        return None
    return d if np.all(np.isfinite(d)) else None


def _damped_newton(mesh, state, mu, pattern):
    """Levenberg-Marquardt step on the exact Hessian: (new state or None, its ratio of
    actual to predicted decrease, the damping it used, the damping for the next step)."""
    hess = pattern.matrix(mesh, state.pos)
    gersh = None
    g = state.grad
    for _ in range(12):
        if mu > 0.0 and gersh is None:
            gersh = sp.diags(np.asarray(abs(hess).sum(axis=1)).ravel())
        d = _solve(hess + mu * gersh if mu > 0.0 else hess, -g)
        if d is not None:
            predicted = float(d @ g + 0.5 * d @ (hess @ d))
            if predicted < 0.0:
                trial = state.moved(mesh, d)
                if state.better(trial, predicted):
                    rho = 1.0 if state.flat(trial) else (trial.energy - state.energy) / predicted
                    used = mu
                    mu = 0.0 if rho > 0.75 and mu <= 1e-6 else mu / 4.0 if rho > 0.75 else mu
                    return trial, rho, used, mu
        mu = max(4.0 * mu, 1e-6)
    return None, 0.0, mu, mu


def _clamped_newton(mesh, state, pattern):
    """Newton step on the clamped (positive semi-definite) Hessian with backtracking (new
    state or None)."""
    hess = pattern.matrix(mesh, state.pos, clamp=True)
    d = _solve(hess, -state.grad)
    if d is None or not d @ state.grad < 0.0:
        return None
    slope = float(d @ state.grad)
    alpha = 1.0
    while alpha >= 1e-6:
        trial = state.moved(mesh, alpha * d)
        if state.better(trial, 1e-3 * alpha * slope / 0.1):
            return trial
        alpha *= 0.5
    return None


def press_force(mesh, node, depth, *, direction=None, x0=None):
    """Reaction force [N] and equilibrium when `node` is pushed to `depth` [m].

    The node is moved from its rest position by `depth` along `direction` (default: the
    inward surface normal, minus the rest vertex normal). Returns (force (3,), StaticResult).
    """
    if direction is None:
        direction = -mesh.vertex_normals()[node]
    target = mesh.node_rest[node] + depth * np.asarray(direction)
    result = solve_static(mesh, [node], target[None, :], x0=x0)
    return node_force(mesh, result.pos, node), result


def dynamic_relaxation(mesh, node, target, *, h=1e-3, max_steps=200000, vel_tol=1e-10):
    """Equilibrium by damped time stepping (an independent check of `solve_static`).

    Runs symplectic Euler sub-steps with the mesh's damping on a copy until every speed is
    below `vel_tol` [m/s]; returns the positions.
    """
    m = mesh.copy()
    stepper = Stepper(m, h, method='symplectic')
    for _ in range(max_steps):
        stepper.step(node, target)
        if np.abs(m.node_vel).max() < vel_tol:
            return m.node_pos.copy()
    raise StaticsError(f'dynamic relaxation did not settle in {max_steps} steps')
