"""Static equilibrium of the mass-spring model (the calibration's force measurement).

Newton's method with a backtracking line search on the total potential energy
U(x) = sum_i Kh_i |x_i - x0_i|^2 / 2 + sum_e Km_e (l_e - r_e)^2 / 2, with some nodes held at
prescribed positions. The Hessian is assembled sparse (scipy.sparse) from the per-edge
blocks of `springs.edge_stiffness`; where the exact Hessian is indefinite (compressed
springs) the step falls back to the clamped, positive definite one.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hapticsub_ros.core.integrators import Stepper
from hapticsub_ros.core.springs import add_home_forces, add_mesh_forces, edge_stiffness, \
    potential_energy


class StaticsError(RuntimeError):
    """The equilibrium solver did not converge."""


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
    """

    pos: np.ndarray
    iterations: int
    residual: float


def _forces(mesh, pos):
    out = np.zeros_like(pos)
    add_home_forces(pos, mesh.node_rest, mesh.node_kh, out)
    add_mesh_forces(pos, mesh.edge_nodes, mesh.edge_rest_length, mesh.edge_km, out)
    return out


def _energy(mesh, pos):
    return potential_energy(pos, mesh.node_rest, mesh.node_kh, mesh.edge_nodes,
                            mesh.edge_rest_length, mesh.edge_km)


def stiffness_matrix(mesh, pos, *, clamp=False):
    """Sparse (3N, 3N) Hessian of U at `pos` (CSR) [N/m]."""
    n, e = mesh.n_nodes, mesh.n_edges
    a = np.zeros(e)
    b = np.zeros((e, 3))
    edge_stiffness(pos, mesh.edge_nodes, mesh.edge_rest_length, mesh.edge_km, clamp, a, b)
    blocks = a[:, None, None] * np.eye(3) + b[:, :, None] * b[:, None, :]
    i, j = mesh.edge_nodes[:, 0].astype(np.int64), mesh.edge_nodes[:, 1].astype(np.int64)
    rows, cols, vals = [], [], []
    r3 = np.arange(3)
    for (p, q, sign) in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        rows.append((3 * p[:, None, None] + r3[None, :, None]).repeat(3, axis=2).ravel())
        cols.append((3 * q[:, None, None] + r3[None, None, :]).repeat(3, axis=1).ravel())
        vals.append(sign * blocks.ravel())
    diag = np.repeat(mesh.node_kh, 3)
    rows.append(np.arange(3 * n))
    cols.append(np.arange(3 * n))
    vals.append(diag)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * n, 3 * n))


def solve_static(mesh, fixed, fixed_pos, *, x0=None, force_tol=None, max_iter=60):
    """Equilibrium positions with nodes `fixed` held at `fixed_pos`.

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
    force_tol : float, optional
        Convergence when every free node's force imbalance is below this [N]; default
        1e-12 * max(Kh) * L.
    """
    fixed = np.atleast_1d(np.asarray(fixed, dtype=np.int64))
    pos = (mesh.node_rest if x0 is None else np.asarray(x0)).astype(np.float64).copy()
    pos[fixed] = np.asarray(fixed_pos, dtype=np.float64).reshape(-1, 3)
    if force_tol is None:
        force_tol = 1e-12 * float(mesh.node_kh.max() + mesh.edge_km.max()) \
            * mesh.element_size()
    free = np.ones(mesh.n_nodes, dtype=bool)
    free[fixed] = False
    dof = np.repeat(free, 3)
    energy = _energy(mesh, pos)
    for it in range(max_iter + 1):
        grad = -_forces(mesh, pos).ravel()
        g = grad[dof]
        residual = float(np.abs(g).max()) if g.size else 0.0
        if residual <= force_tol:
            return StaticResult(pos, it, residual)
        if it == max_iter:
            break
        step = None
        for clamp in (False, True):
            hess = stiffness_matrix(mesh, pos, clamp=clamp)[dof][:, dof].tocsc()
            try:
                d = spla.spsolve(hess, -g)
            except RuntimeError:
                continue
            if np.all(np.isfinite(d)) and d @ g < 0.0:
                step = d
                break
        if step is None:
            step = -g / np.repeat(mesh.node_kh[free], 3)
        alpha, slope = 1.0, float(step @ g)
        while True:
            trial = pos.copy()
            trial.reshape(-1)[dof] += alpha * step
            e_trial = _energy(mesh, trial)
            if e_trial <= energy + 1e-4 * alpha * slope:
                break
            # Near the solution U is flat to rounding: accept a step that lowers the force.
            g_trial = -_forces(mesh, trial).ravel()[dof]
            if np.abs(g_trial).max() < residual and alpha == 1.0 \
                    and abs(e_trial - energy) <= 1e-12 * max(abs(energy), 1e-300):
                break
            alpha *= 0.5
            if alpha < 1e-12:
                raise StaticsError(f'line search failed at Newton iteration {it} '
                                   f'(force imbalance {residual:.3e} N)')
        pos, energy = trial, e_trial
    raise StaticsError(f'no equilibrium after {max_iter} Newton iterations '
                       f'(force imbalance {residual:.3e} N > {force_tol:.3e} N)')


def node_force(mesh, pos, node):
    """Sum of all spring forces on `node` at positions `pos` [N] (the reaction force)."""
    f = -mesh.node_kh[node] * (pos[node] - mesh.node_rest[node])
    e = mesh.edge_nodes
    for col, sign in ((0, 1.0), (1, -1.0)):
        sel = np.flatnonzero(e[:, col] == node)
        if len(sel):
            d = pos[e[sel, 1]] - pos[e[sel, 0]]
            length = np.linalg.norm(d, axis=1)
            s = mesh.edge_km[sel] * (length - mesh.edge_rest_length[sel]) / length
            f = f + sign * (s[:, None] * d).sum(axis=0)
    return f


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
