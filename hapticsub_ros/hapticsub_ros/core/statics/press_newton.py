"""The calibration's press solved with the area's constant as one more unknown.

The calibration asks for the scale s of the subdivided area's spring constants at which the
press of the contact node C to depth x needs the coarse mesh's force T. Brent's method on
s (core.lut_calibration.solve_monotone) finds it with a full equilibrium solve per trial
value: ten or more solves of a few Newton iterations each. Here the equilibrium and the
force condition are one system of n + 1 equations in the free coordinates u and s,

    g(u, s) = dU/du = 0                 (equilibrium of every free node, n equations)
    F(u, s) = |f_C(u, s)| = T           (the reaction force on the held node),

solved by Newton's method on the bordered Jacobian [[H, b], [c^T, d]] with H = d2U/du2 (the
equilibrium solve's own Hessian), b = dg/ds, c = dF/du, d = dF/ds. One sparse LU of H per
iteration serves both right-hand sides (Schur complement on the border):

    H y1 = -g,   H y2 = b,   ds = (T - F - c.y1) / (d - c.y2),   du = y1 - ds y2.

d - c.y2 is dF/ds along the equilibria, positive where the force grows with the constant
(the monotone problem Brent's bracket assumes). Started from the last depth's solution
(continuation along the grid), it takes two to four iterations per depth.

The area's constants are affine in s (`AreaLaw`): K'h / Kh = kh0 + kh1 s, K'm / Km =
km0 + km1 s. That covers the fixed ratio (s = K'h / Kh, K'm = q K'h) and the report's
searches of K'm with K'h held. U is then affine in s too, so b and d come from the springs
with the derivative constants (kh1 Kh, km1 Km on the area, 0 elsewhere).

Accepted only when it holds what the old search held, and more:
- every free node balanced to statics' stopping rule (FORCE_RTOL of the largest spring force,
  at least FLOOR_FACTOR round-off floors);
- the force within the search's relative tolerance of T (or the floor);
- a stable equilibrium: H positive definite at the solution and at every iterate (every
  pivot of its LDL^T factorisation, core.ldl, > 0: Sylvester's law of inertia). An
  energy-descending solve (statics.solve_static) finds only such minima; Newton's method on
  g = 0 could also converge to a saddle of a buckling membrane.
Otherwise `Unconverged` is raised and the caller falls back to the bracketing search.
"""
from dataclasses import dataclass

import numpy as np

from hapticsub_ros.core.statics.ldl import LdlPattern
from hapticsub_ros.core.springs import add_home_forces, add_mesh_forces, edge_stiffness, \
    internal_forces, stopping_measures_of
from hapticsub_ros.core.statics.statics import FLOOR_FACTOR, FORCE_RTOL

# Iterations before a solve gives up (continuation needs 2-6, chord steps included; a point
# that takes more is left to the bracketing search).
MAX_ITER = 30
# A chord step (the last factorisation reused) must cut the residual by this factor, or H is
# factorised afresh at the current iterate.
CONTRACTION = 0.1
# A step that changes s by more than this factor is not trusted (the search takes over).
MAX_S_FACTOR = 4.0


class Unconverged(RuntimeError):
    """The bordered Newton solve did not reach a stable equilibrium at the target force."""


@dataclass(frozen=True)
class AreaLaw:
    """The area's constants as affine functions of the unknown s (scales of the coarse
    constants, dimensionless): K'h / Kh = kh0 + kh1 s on the area's nodes, K'm / Km =
    km0 + km1 s on its edges."""

    kh0: float
    kh1: float
    km0: float
    km1: float

    def scales(self, s):
        """(K'h / Kh, K'm / Km) at s."""
        return self.kh0 + self.kh1 * s, self.km0 + self.km1 * s


@dataclass
class Solved:
    """A bordered solve's outcome: the scale s, the equilibrium (N, 3) [m], iterations."""

    s: float
    pos: np.ndarray
    iterations: int


class BorderedPress:
    """The press of one held node of a refinement's mesh, with its area law's scale as the
    (n + 1)-th unknown (`solve`), or with the constants as they are (`equilibrium`).

    Parameters
    ----------
    refinement : subdivision.Refinement or None
        Its mesh's area constants are set by each `solve` (left at the solution's).
    mesh : Mesh
        The mesh pressed (refinement.mesh when there is one).
    node : int
        The held contact node.
    pattern : statics.HessianPattern
        Of the mesh with `node` held (the equilibrium solve's, shared).
    """

    def __init__(self, refinement, node, pattern, mesh=None):
        self.refinement = refinement
        self.mesh = refinement.mesh if mesh is None else mesh
        self.node = int(node)
        self.pattern = pattern
        self.dof = pattern.dof
        self.free_index = np.cumsum(self.dof) - 1
        e = self.mesh.edge_nodes
        self.incident = np.flatnonzero((e[:, 0] == node) | (e[:, 1] == node))
        other = np.where(e[self.incident, 0] == node, e[self.incident, 1],
                         e[self.incident, 0])
        self.other = other.astype(np.int64)
        self._derivative = {}
        self._ldl = None      # ldl.LdlPattern of H (ordering and symbolic analysis, once)
        self.iterations = 0   # Newton iterations over all solves (for the benchmark)
        self.factorisations = 0

    def _derivative_constants(self, law):
        """(node Kh, edge Km) [N/m] of dU/ds: kh1 Kh on the area's nodes, km1 Km on its
        edges, 0 elsewhere."""
        if law not in self._derivative:
            ref = self.refinement
            kh = np.zeros(self.mesh.n_nodes)
            kh[ref.area_nodes] = law.kh1 * ref.coarse_kh[ref.area_nodes]
            km = np.zeros(len(self.mesh.edge_km))
            km[ref.area_edges] = law.km1 * ref.coarse_km
            self._derivative[law] = (kh, km)
        return self._derivative[law]

    def solve(self, target_pos, target_force, law, s, pos, *, force_rtol):
        """The scale s and equilibrium at which the node held at `target_pos` (3,) [m] needs
        `target_force` [N] to within `force_rtol` of it, Newton from (`s`, `pos`). Raises
        Unconverged."""
        mesh, c, dof = self.mesh, self.node, self.dof
        pos = np.array(pos, dtype=np.float64)
        pos[c] = target_pos
        flat = pos.reshape(-1)
        dkh, dkm = self._derivative_constants(law)
        s0 = float(s)
        factors, last = None, None
        for it in range(MAX_ITER):
            self.refinement.scale_area(*law.scales(s))
            force = internal_forces(mesh, pos, damping=False)
            grad = -force.reshape(-1)[dof]
            dforce = np.zeros_like(pos)      # d(force)/ds
            # The constants are factors of the laws' forces: d(force)/ds is the force of the
            # derivative constants under the same laws.
            add_home_forces(pos, mesh.node_rest, dkh, dforce, mesh.law.home_b)
            add_mesh_forces(pos, mesh.edge_nodes, mesh.edge_rest_length, dkm, dforce,
                            mesh.law.mesh_b)
            fc = force[c]
            f = float(np.linalg.norm(fc))
            if not f > 0.0:
                raise Unconverged('no reaction force')
            unit = fc / f
            floor, scale = stopping_measures_of(mesh, pos)
            tol = max(FORCE_RTOL * scale, FLOOR_FACTOR * floor)
            force_tol = max(force_rtol * target_force, FLOOR_FACTOR * floor)
            measure = max(float(np.abs(grad).max()) / tol if grad.size else 0.0,
                          abs(f - target_force) / force_tol)
            if measure <= 1.0:
                self.iterations += it
                return Solved(float(s), pos, it)
            factors, last = self._factors_for(pos, factors, measure, last)
            y1 = factors.solve(-grad)
            y2 = factors.solve(-dforce.reshape(-1)[dof])     # H^-1 dg/ds
            cvec = self._force_gradient(pos, unit)
            slope = float(unit @ dforce[c]) - float(cvec @ y2)   # dF/ds along equilibria
            if not slope > 0.0 or not np.isfinite(slope):
                raise Unconverged(f'dF/ds = {slope:g} along the equilibria')
            ds = (target_force - f - float(cvec @ y1)) / slope
            s_new = s + ds
            if not (s0 / MAX_S_FACTOR < s_new < s0 * MAX_S_FACTOR) or not s_new > 0.0:
                raise Unconverged(f's left the trusted range ({s_new:g} from {s0:g})')
            step = y1 - ds * y2
            if not np.all(np.isfinite(step)):
                raise Unconverged('non-finite step')
            flat[dof] += step
            s = s_new
        raise Unconverged(f'no convergence in {MAX_ITER} iterations')

    def equilibrium(self, target_pos, pos):
        """Equilibrium (N, 3) [m] with the node held at `target_pos` and the mesh's current
        constants: Newton's method from `pos` (`_factors_for`: H refactorised where the
        last one no longer contracts), held to statics' stopping rule. Raises
        Unconverged."""
        mesh, c, dof = self.mesh, self.node, self.dof
        pos = np.array(pos, dtype=np.float64)
        pos[c] = target_pos
        flat = pos.reshape(-1)
        factors, last = None, None
        for it in range(MAX_ITER):
            grad = -internal_forces(mesh, pos, damping=False).reshape(-1)[dof]
            floor, scale = stopping_measures_of(mesh, pos)
            tol = max(FORCE_RTOL * scale, FLOOR_FACTOR * floor)
            measure = float(np.abs(grad).max()) / tol if grad.size else 0.0
            if measure <= 1.0:
                self.iterations += it
                return pos
            factors, last = self._factors_for(pos, factors, measure, last)
            step = factors.solve(-grad)
            if not np.all(np.isfinite(step)):
                raise Unconverged('non-finite step')
            flat[dof] += step
        raise Unconverged(f'no convergence in {MAX_ITER} iterations')

    def _factors_for(self, pos, factors, measure, last):
        """(factors, measure) for the next step: the factors of H at `pos` on a solve's
        first iterate and wherever the last step did not cut the residual `measure` (in
        tolerances) by CONTRACTION; else the last ones again (a chord step: its fixed point
        is the same solution, each step costs two triangular solves instead of a
        factorisation). Every iterate where H is factorised is checked positive definite."""
        if factors is None or measure > CONTRACTION * last:
            factors = self._factorise(pos)
        return factors, measure

    def _factorise(self, pos):
        """LDL^T factors of H at `pos`; Unconverged where H is not positive definite (no
        stable equilibrium near: the energy-descending search takes over)."""
        hess = self.pattern.matrix(self.mesh, pos)
        if self._ldl is None:
            self._ldl = LdlPattern(hess)
        self.factorisations += 1
        factors = self._ldl.factor(hess)
        if not factors.positive:
            raise Unconverged('the Hessian is not positive definite')
        return factors

    def _force_gradient(self, pos, unit):
        """dF/du (n_free,): F = |f_C| changes with the free neighbours of C through the
        stiffness blocks K_e of C's edges (df_C/dx_j = K_e)."""
        mesh = self.mesh
        inc = self.incident
        a, g = np.zeros(len(inc)), np.zeros(len(inc))
        d = np.zeros((len(inc), 3))
        edge_stiffness(mesh.model()._replace(edge_nodes=mesh.edge_nodes[inc],
                                             edge_rest_length=mesh.edge_rest_length[inc],
                                             edge_km=mesh.edge_km[inc]), pos, False, a, g, d)
        # unit^T K_e = a unit + g (unit . d) d
        rows = a[:, None] * unit[None, :] + (g * (d @ unit))[:, None] * d
        out = np.zeros(int(self.dof.sum()))
        for j, row in zip(self.other, rows):
            if self.dof[3 * j]:
                k = self.free_index[3 * j]
                out[k:k + 3] += row
        return out
