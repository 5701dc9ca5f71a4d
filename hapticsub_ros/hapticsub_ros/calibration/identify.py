"""A tissue fitted to a measured indentation curve (`hapticsub identify`).

The model of the measurement is the scene's coarse mesh pressed as the data were taken: by
its contact node along the inward normal (or by a ball of the tool's radius), quasi-static.
Its force is

    F(t) = Kh G(d(t); b_h, b_m) - q(t),   tau dq/dt = p Kh G(d(t)) - q,   q(0) = 0,

with G the elastic press force per unit Kh of the mesh with Km = ratio Kh (static solves,
`lut_calibration.coarse_press`), and q the relaxation of `laws.py`: under a press and hold
its free nodes stay at the elastic equilibrium, so that one ODE is the whole mesh's
response (exact for the quasi-static press; solved exactly for G piecewise linear in time,
`relaxed_response`). F is linear in Kh: Kh is solved in closed form for every other
parameter (variable projection), and scipy's least_squares fits those: the home stiffening
b_h (as b_h d_max), optionally b_m, and with a timed hold p and tau. G is computed on a grid
of depths up to the deepest and interpolated (monotone cubic), once per (b_h, b_m).

The report's uncertainties are the fit's standard errors, sigma^2 (J^T J)^-1 with J the
residual's Jacobian in every parameter Kh included (the residual's spread sigma^2 =
SSR / (n - m)); its conditioning is the condition number of J with each column scaled by
its parameter (relative sensitivities).
"""
from dataclasses import dataclass, field
import math

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import least_squares

from hapticsub_ros.calibration.curves import HOLD_POINTS
from hapticsub_ros.core.laws import TissueLaw
from hapticsub_ros.core.statics.lut_calibration import coarse_press
from hapticsub_ros.core.statics.statics import StaticsError

# The fit's target: RMS error at most this part of the peak force.
TARGET_RMS = 0.03
GRID_POINTS = 24        # depths G is solved at
MAX_BETA = 30.0         # b_h d_max (e^30: the force's slope grows 1e13-fold: no tissue)
MAX_MESH_B = 10.0     # b_m: e^10 stiffer at strain 1
MAX_PART = 0.95         # p: at most 95% of the force relaxes
TAU_RANGE = (1e-3, 1e4)
# Above this condition number of the relative-sensitivity Jacobian a fit warns that the
# curve leaves some constants undetermined (the fits that do determine them: 10-60 in
# docs/benchmarks/tissue_laws.md; home and mesh stiffening together from one press: 1e13
# and more).
ILL_CONDITIONED = 1e6


class PressCurve:
    """G(d; b_h, b_m): the scene's coarse press force per unit Kh [N per N/m] at depths
    [m] (`unit_force`); the solves kept per (b_h, b_m)."""

    def __init__(self, coarse, node, depth_max, *, tool_radius=0.0, progress=None):
        self.kh = float(coarse.node_kh[node])
        self.problem = coarse_press(coarse, node, tool_radius)
        self.grid = float(depth_max) * np.linspace(0.0, 1.0, GRID_POINTS + 1)
        self._curves = {}
        self.solves = 0
        self.progress = progress

    def unit_force(self, home_b, mesh_b, depth):
        """G at `depth` (array) for stiffening (home_b [1/m], mesh_b)."""
        key = (float(home_b), float(mesh_b))
        spline = self._curves.get(key)
        if spline is None:
            self.problem.mesh.law = TissueLaw(home_b=key[0], mesh_b=key[1])
            forces = [0.0] + [self.problem.force(d) / self.kh for d in self.grid[1:]]
            self.solves += GRID_POINTS
            spline = self._curves[key] = PchipInterpolator(self.grid, forces)
            if self.progress is not None:
                self.progress(len(self._curves), key)
        return spline(np.minimum(depth, self.grid[-1]))


def relaxed_response(time, elastic, part, tau):
    """F = f_e - q with tau dq/dt = part f_e - q, q = 0 at time[0], f_e piecewise linear in
    time between the samples (solved exactly on each interval)."""
    out = np.empty_like(elastic)
    q = 0.0
    out[0] = elastic[0]
    for k in range(1, len(time)):
        dt = time[k] - time[k - 1]
        slope = (elastic[k] - elastic[k - 1]) / dt
        decay = math.exp(-dt / tau)
        q = part * (elastic[k] - slope * tau) + (q - part * (elastic[k - 1] - slope * tau)) * decay
        out[k] = elastic[k] - q
    return out


@dataclass
class Fit:
    """A fitted tissue: its constants, the fit's quality and the model's curve."""

    home_stiffness: float            # Kh [N/m]
    mesh_stiffness: float            # Km [N/m]
    law: TissueLaw
    model_force: np.ndarray          # the model's force at the data's points [N]
    rms: float                       # RMS error [N]
    peak: float                      # the data's peak force [N]
    names: list = field(default_factory=list)       # fitted parameters, SI names
    values: list = field(default_factory=list)
    errors: list = field(default_factory=list)      # their standard errors
    condition: float = math.nan
    warnings: list = field(default_factory=list)
    evaluations: int = 0
    solves: int = 0

    @property
    def relative_rms(self):
        """RMS error over the peak force."""
        return self.rms / self.peak


class _Problem:
    """The residual of a fit: parameters x = (b_h d_max[, b_m][, p, tau])."""

    def __init__(self, curve, press, ratio, fit_mesh, relax):
        self.curve, self.press, self.ratio = curve, press, ratio
        self.fit_mesh, self.relax = fit_mesh, relax
        self.dmax = float(curve.depth.max())
        self.evaluations = 0

    def unpack(self, x):
        """(b_h, b_m, p, tau) of x."""
        k = 1
        mesh_b = 0.0
        if self.fit_mesh:
            mesh_b, k = float(x[1]), 2
        part, tau = (float(x[k]), float(x[k + 1])) if self.relax else (0.0, 1.0)
        return float(x[0]) / self.dmax, mesh_b, part, tau

    def unit(self, x):
        """The model's force per unit Kh at the data's points."""
        home_b, mesh_b, part, tau = self.unpack(x)
        g = self.press.unit_force(home_b, mesh_b, self.curve.depth)
        return relaxed_response(self.curve.time, g, part, tau) if self.relax else g

    def scale(self, g):
        """Kh [N/m] of least squares for the unit force g."""
        gg = float(g @ g)
        return float(g @ self.curve.force) / gg if gg > 0.0 else 0.0

    def residual(self, x):
        """(model - data) / peak, Kh solved for."""
        self.evaluations += 1
        try:
            g = self.unit(x)
        except StaticsError:
            return np.full(len(self.curve.force), 10.0)   # a failed solve: a bad point
        return (self.scale(g) * g - self.curve.force) / self.curve.peak


def fit_curve(curve, coarse, node, *, tool_radius=0.0, fit_mesh=False, progress=None):
    """Fit a tissue to `curve` (`curves.Curve`) on the coarse mesh `coarse` (its Km / Kh is
    the ratio kept) pressed at `node`; `progress(text)` is told each step. Returns `Fit`."""
    say = progress or (lambda text: None)
    ratio = float(np.mean(coarse.edge_km)) / float(coarse.node_kh[node])
    relax = len(curve.hold) > 0
    warnings = _shape_warnings(curve)
    press = PressCurve(coarse, node, curve.depth.max(), tool_radius=tool_radius,
                       progress=lambda n, key: say(f'press curve {n}: b_h = {key[0]:.4g} 1/m'
                                                   f', b_m = {key[1]:.4g}'))
    problem = _Problem(curve, press, ratio, fit_mesh, relax)
    x0, low, high = [1.0], [0.0], [MAX_BETA]
    if fit_mesh:
        x0, low, high = x0 + [1.0], low + [0.0], high + [MAX_MESH_B]
    if relax:
        held = curve.force[curve.hold]
        drop = (held[0] - held[-1]) / held[0] if held[0] > 0 else 0.0
        span = curve.time[curve.hold[-1]] - curve.time[curve.hold[0]]
        x0 += [min(max(1.3 * drop, 0.01), 0.9),
               min(max(span / 3.0, 2 * TAU_RANGE[0]), 0.5 * TAU_RANGE[1])]
        low, high = low + [0.0, TAU_RANGE[0]], high + [MAX_PART, TAU_RANGE[1]]
    best = None
    for beta in (0.5, 3.0):       # two starts: a near-linear and a stiffening curve
        x0[0] = beta
        say(f'fitting from b_h d_max = {beta:g}')
        result = least_squares(problem.residual, x0, bounds=(low, high), x_scale='jac',
                               diff_step=1e-4, xtol=1e-10, ftol=1e-12, gtol=1e-12,
                               max_nfev=200)
        if best is None or result.cost < best.cost:
            best = result
    return _finish(problem, best, warnings, high)


def _shape_warnings(curve):
    """What in the data no press can follow (the fit goes on, and states its error)."""
    out = []
    if curve.time is None or not len(curve.hold):
        falls = np.flatnonzero(np.diff(curve.force) < 0.0)
        if len(falls):
            out.append(f'the force falls as the depth grows (from depth '
                       f'{curve.depth[falls[0]] * 1e3:.4g} mm) without a hold: no press can '
                       'follow that')
    if curve.time is not None and not len(curve.hold):
        out.append('time_s is given but the curve has no hold at its deepest depth '
                   f'(at least {HOLD_POINTS} points): relaxation is not fitted')
    return out


def _finish(problem, result, warnings, high):
    """The `Fit` of a least_squares result: constants, errors, conditioning, warnings."""
    x = result.x
    g = problem.unit(x)
    kh = problem.scale(g)
    home_b, mesh_b, part, tau = problem.unpack(x)
    model = kh * g
    curve = problem.curve
    rms = float(np.sqrt(np.mean((model - curve.force) ** 2)))
    names = ['home_stiffness', 'home_stiffening']
    values = [kh, home_b]
    if problem.fit_mesh:
        names.append('mesh_stiffening')
        values.append(mesh_b)
    if problem.relax:
        names += ['relaxed_home_stiffness', 'relaxation_time_s']
        values += [kh * (1.0 - part), tau]
    try:
        errors, condition = _uncertainty(problem, x, kh, g)
    except StaticsError as exc:
        errors, condition = [math.inf] * len(names), math.nan
        warnings.append(f'no uncertainty: a press next to the fit did not solve ({exc})')
    for i, hi in enumerate(high):      # at a lower bound (0) a law is linear: no warning
        if x[i] >= hi * (1 - 1e-9):
            warnings.append(f'{names[i + 1]} ended at the upper bound of its search '
                            f'({values[i + 1]:.4g})')
    fit = Fit(home_stiffness=kh, mesh_stiffness=kh * problem.ratio,
              law=TissueLaw(home_b=home_b, mesh_b=mesh_b, relax_part=part, relax_tau=tau),
              model_force=model, rms=rms, peak=curve.peak, names=names, values=values,
              errors=errors, condition=condition, warnings=warnings,
              evaluations=problem.evaluations, solves=problem.press.solves)
    # A constant whose standard error passes its value (or the size where it starts to
    # matter: b_h d_max = 1, b_m = 1, 1% of Kh relaxing) is not determined by the curve.
    floors = {'home_stiffening': 1.0 / problem.dmax, 'mesh_stiffening': 1.0,
              'relaxed_home_stiffness': 0.01 * kh}
    loose = [n for n, v, e in zip(names, values, errors) if not e <= max(abs(v),
                                                                          floors.get(n, 0.0))]
    if loose or condition > ILL_CONDITIONED:
        warnings.append(f'the curve does not determine {", ".join(loose) or "its constants"} '
                        f'(standard error above the value; conditioning {condition:.3g}): '
                        'a single press does not tell home from mesh stiffening apart')
    if fit.relative_rms > TARGET_RMS:
        warnings.append(f'the fit is {100 * fit.relative_rms:.2f}% RMS of the peak off the '
                        f'data (target {100 * TARGET_RMS:g}%): the model cannot follow this '
                        'curve closely; the tissue is the best fit, not a good one')
    return fit


def _uncertainty(problem, x, kh, g):
    """Standard errors of the parameters in their SI units (`Fit.names` order) and the
    condition number of the relative-sensitivity Jacobian."""
    curve = problem.curve
    cols = [g]                           # d model / d Kh
    steps = []
    for i in range(len(x)):
        step = 1e-5 * max(abs(x[i]), 1e-3)
        up, down = np.array(x, dtype=float), np.array(x, dtype=float)
        up[i] += step
        down[i] = max(down[i] - step, 0.0)
        cols.append(kh * (problem.unit(up) - problem.unit(down)) / (up[i] - down[i]))
        steps.append(step)
    jac = np.column_stack(cols)
    n, m = jac.shape
    ssr = float(np.sum((kh * g - curve.force) ** 2))
    sigma2 = ssr / max(n - m, 1)
    # Relative sensitivities: each column times its parameter, b_h d_max at least 1 (an
    # e-fold over the curve) and p at least 0.01, so that a law at its linear bound (0)
    # is not taken for an unidentifiable one.
    floors = [0.0, 1.0] + ([1.0] if problem.fit_mesh else []) + \
        ([0.01, 0.0] if problem.relax else [])
    params = np.maximum(np.concatenate([[kh], np.abs(x)]), floors)
    scaled = jac * np.where(params > 0, params, 1.0)
    try:
        cov = sigma2 * np.linalg.inv(jac.T @ jac)
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        cov = np.full((m, m), math.inf)
        std = np.full(m, math.inf)
    condition = float(np.linalg.cond(scaled))
    # Into the SI parameters: b_h = x0 / d_max, Kh_inf = Kh (1 - p).
    out = [std[0], std[1] / problem.dmax]
    k = 2
    if problem.fit_mesh:
        out.append(std[2])
        k = 3
    if problem.relax:   # Kh_inf = Kh (1 - p): Kh and p covary
        part = x[k - 1]
        var = (1 - part) ** 2 * cov[0, 0] + kh ** 2 * cov[k, k] - \
            2.0 * kh * (1 - part) * cov[0, k]
        out.append(math.sqrt(max(var, 0.0)) if np.isfinite(var) else math.inf)
        out.append(std[k + 1])
    return [float(v) for v in out], condition
