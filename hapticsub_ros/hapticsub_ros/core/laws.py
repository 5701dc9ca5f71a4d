"""Spring laws of a tissue: strain stiffening and relaxation (the paper's future work,
"nonlinear springs to simulate complex deformation such as that of human tissues").

Stiffening, an exponential law per spring kind (Fung's law of soft tissue in one
dimension, f = k (e^(b s) - 1) / b, odd in s):

- home spring of node i, displacement u = x - x0, s = |u| [m], stiffening b_h [1/m]:
  force -k phi(s) u / s with phi(s) = expm1(b_h s) / b_h; tangent k e^(b_h s) along u,
  k phi(s) / s across it. Energy k (e^(b_h s) - 1 - b_h s) / b_h^2.
- mesh spring of rest length r, length l, strain e = (l - r) / r, stiffening b_m [-] (per
  unit strain): tension Km r sign(e) expm1(b_m |e|) / b_m; tangent Km e^(b_m |e|).
  Energy Km r^2 (e^(b_m |e|) - 1 - b_m |e|) / b_m^2.

Both reduce to the linear springs (k s, Km (l - r)) as b -> 0; at b = 0 exactly the
linear expressions are evaluated (every kernel branches on b == 0 before anything else),
so that a tissue without the keys steps bit for bit as before.

Why these variables: under subdivision the fine mesh carries the same displacement field
with springs of half the rest length. A mesh law in strain stiffens a fine spring at the
strain its coarse parent would (b_m needs no scaling with L' / L), and a home law in
displacement stiffens a fine node at the displacement the coarse node there has (b_h needs
none either). What subdivision changes besides is the count of springs sharing the load;
the calibrated table scales the constants k for it, depth by depth, as for linear springs.

Relaxation: Fung's quasi-linear viscoelasticity with one exponential term. Each node's
elastic force f_e (all its springs, home and mesh) is resisted by an internal force q, its
Maxwell arm: the node feels f_e - q and tau dq/dt = p f_e - q, p = 1 - Kh_inf / Kh
(Kh the instantaneous home stiffness, Kh_inf the relaxed one, tau the relaxation time).
For linear springs this is the standard linear solid with the mesh's stiffness matrix K:
instantaneous K, relaxed (1 - p) K, and it dissipates (dE/dt = -p (x - y)^T K (x - y) /
tau, y the arm's position). Held at a depth, the free nodes stay at the elastic
equilibrium (their f_e and q stay 0) and the contact's force follows one node's ODE:
F(t) = f_e(d) (1 - p (1 - e^(-t/tau))) after a step to depth d. So the relaxed force is
(1 - p) times the elastic one on every configuration: the table calibrated on the elastic
force keeps the viscoelastic force too. q is state (`TissueState.node_relax`, N x 3 [N]),
carried across configuration switches; each (sub-)step advances it exactly for f_e held
over the step: q += (1 - e^(-h/tau)) (p f_e - q).

The kernel helpers here are inlined into springs.py, symplectic.py, implicit.py and
held.py; an edit here recompiles those kernels too (their cache is named by every core
source, core/jit.py).
"""
from dataclasses import dataclass

import numba as nb
import numpy as np

from hapticsub_ros.core.jit import JIT


@dataclass(frozen=True)
class TissueLaw:
    """A tissue's spring laws (see the module docstring); the default is linear, elastic."""

    home_b: float = 0.0       # home-spring stiffening b_h [1/m]
    mesh_b: float = 0.0       # mesh-spring stiffening b_m [-] (per unit strain)
    relax_part: float = 0.0   # p = 1 - Kh_inf / Kh, in [0, 1)
    relax_tau: float = 1.0    # relaxation time tau [s]

    @property
    def linear(self):
        """True when both springs are linear."""
        return self.home_b == 0.0 and self.mesh_b == 0.0

    @property
    def relaxes(self):
        """True when the tissue relaxes (p > 0)."""
        return self.relax_part > 0.0

    def digest(self):
        """Bytes naming the law (for cache keys of what is computed from a tissue)."""
        return np.array([self.home_b, self.mesh_b, self.relax_part, self.relax_tau]).tobytes()


LINEAR = TissueLaw()


@nb.njit(inline='always', **JIT)
def home_terms(b, kh, ux, uy, uz):
    """Home spring of displacement u (b != 0): (c, w) with the force -c u [N] and the
    stiffness block c I + w u u^T [N/m] (w = (k e^(b s) - c) / s^2, s = |u|)."""
    s2 = ux * ux + uy * uy + uz * uz
    if s2 <= 0.0:
        return kh, 0.0
    s = np.sqrt(s2)
    grown = np.expm1(b * s)      # e^(b s) - 1: one exponential for the force and tangent
    c = kh * grown / (b * s)
    return c, (kh * (grown + 1.0) - c) / s2


@nb.njit(inline='always', **JIT)
def mesh_terms(b, l2, rest_len, km):
    """Mesh spring of squared length l2 > 0 (b != 0): (c, g) as `springs.spring_terms`:
    the pull on node i is c (x_j - x_i), the stiffness block c I + g d d^T."""
    length = np.sqrt(l2)
    strain = (length - rest_len) / rest_len
    mag = abs(strain)
    grown = np.expm1(b * mag)
    tension = km * rest_len * grown / b
    if strain < 0.0:
        tension = -tension
    c = tension / length
    return c, (km * (grown + 1.0) - c) / l2


@nb.njit(inline='always', **JIT)
def expm1_less(x):
    """e^x - 1 - x for x >= 0 without the cancellation of expm1(x) - x at small x (its
    series below 1e-3: relative error under 1e-15)."""
    if x < 1e-3:
        return x * x * (0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0 + x / 120.0)))
    return np.expm1(x) - x


@nb.njit(inline='always', **JIT)
def home_law_energy(b, kh, s2):
    """Energy of a home spring (b != 0) at squared displacement s2 [J]."""
    return kh * expm1_less(b * np.sqrt(s2)) / (b * b)


@nb.njit(inline='always', **JIT)
def mesh_law_energy(b, km, rest_len, length):
    """Energy of a mesh spring (b != 0) of `length` [J]."""
    x = b * abs(length - rest_len) / rest_len
    return km * rest_len * rest_len * expm1_less(x) / (b * b)


@nb.njit(inline='always', **JIT)
def relax_node(model, state, i, fx, fy, fz, h):
    """Advance node i's Maxwell arm q over h [s] with its elastic force f_e = (fx, fy, fz)
    held: q += (1 - e^(-h/tau)) (p f_e - q)."""
    a = -np.expm1(-h / model.relax_tau)
    p, q = model.relax_part, state.node_relax
    q[i, 0] += a * (p * fx - q[i, 0])
    q[i, 1] += a * (p * fy - q[i, 1])
    q[i, 2] += a * (p * fz - q[i, 2])
