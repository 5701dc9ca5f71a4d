"""Calibration of the subdivided area's spring constants (paper sections 3.2-3.4).

For a contact node C pushed to depth x along the inward normal, the coarse mesh needs force
Fc(x) (static equilibrium). After k-ring subdivision the area's home constant K'h and mesh
constant K'm are chosen so that the subdivided mesh needs the same force (paper eq. 4):

- `fixed_ratio` (the paper's recommendation, section 3.2.4): K'm = q K'h with q fixed
  (default q = Km / Kh); solve for K'h.
- `eq5`: K'h = Kh N / N' (paper eq. 5); solve for K'm.
- `kh_unchanged`: K'h = Kh; solve for K'm.

Each unknown is found by Newton's method on the equilibrium and the force condition together
(core.press_newton: the constant is one more unknown), continued along the depth grid from
the last depth's solution. Where that does not reach a stable equilibrium at the target
force, Brent's bracketing method on the force residual (monotone in the unknown), with a
full equilibrium solve per trial value, takes over: the search both solvers are held to
(`Calibrator(solver='brent')` uses only it). Where no bracket exists within the search
range the point is reported as having no solution (NaN in the table) instead of a wrong
value.
"""
from dataclasses import dataclass, field
import datetime

import numpy as np

from hapticsub_ros import __version__
from hapticsub_ros.core.contact.ball import footprint
from hapticsub_ros.core.statics.ball_statics import BallAreaPress, BallPress
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.statics.press_newton import AreaLaw
from hapticsub_ros.core.statics.press_problems import ROOT_RTOL, SOLVERS, AreaProblem, NoSolution, \
    PressProblem, solve_monotone
from hapticsub_ros.core.statics.statics import FLOOR_FACTOR, FORCE_RTOL, StaticsError
from hapticsub_ros.core.surface.subdivision import Topology, refine

__all__ = ['AreaProblem', 'Calibration', 'Calibrator', 'NoSolution', 'PressProblem',
           'ROOT_RTOL', 'SOLVERS', 'SolveError', 'check_force', 'check_forces',
           'choose_ratio_for_shape', 'default_grid', 'lut_entry', 'shape_error',
           'solve_monotone']


class SolveError(HapticsubError, RuntimeError):
    """An equilibrium solve failed during calibration; the message names the ring count,
    the method and x / L, and the solver's reason."""


def default_grid(points=50, low=0.02, high=1.0):
    """The x / L grid of the tables: `points` evenly spaced values in [low, high]."""
    return np.round(np.linspace(low, high, points), 12)


@dataclass
class Calibration:
    """Outcome of calibrating one scene's contact node for one tissue."""

    x_over_l: np.ndarray
    element_size: float
    coarse_force: np.ndarray
    n_area: dict = field(default_factory=dict)         # rings -> (N, N')
    fixed_ratio: dict = field(default_factory=dict)    # (rings, q) -> (kh_scale, km_scale)
    # (method, rings[, q]) -> {x / L: why that point has no solution}
    no_solution: dict = field(default_factory=dict)
    eq5: dict = field(default_factory=dict)            # rings -> (kh_scale, km_scale)
    kh_unchanged: dict = field(default_factory=dict)   # rings -> (kh_scale, km_scale)
    unchanged_force: dict = field(default_factory=dict)  # rings -> force [N]
    provenance: dict = field(default_factory=dict)


def coarse_press(coarse, node, tool_radius=0.0, *, solver='newton'):
    """The press of a copy of `coarse` at `node` along its inward normal: by the node
    (`press_problems.PressProblem`) or, with `tool_radius` R [m] > 0, by a ball of R
    (`ball_statics.BallPress`, the node held at its lowest point); `.force(depth)` [N]."""
    direction = -coarse.vertex_normals()[node]
    if tool_radius:
        return BallPress(coarse.copy(), coarse.node_rest[node], direction, float(tool_radius),
                         pin=node)
    return PressProblem(coarse.copy(), node, direction, solver=solver)


class Calibrator:
    """Calibrates the area constants around one node of a coarse mesh.

    Parameters
    ----------
    coarse : Mesh
        Coarse mesh at rest with the tissue's constants (uniform Kh, Km).
    node : int
        Contact node (the flat patch's centre, the hemisphere's pole, a sampled node).
    tool_radius : float
        A ball tool's radius R [m] (core/contact/ball.py): both meshes are pressed by the ball
        (core/statics/ball_statics.BallPress: the contact node held at its lowest point, at the
        depth below the coarse rest position, every other node kept out), and the area's
        rings are counted from the ball's footprint (`ball.footprint`). 0: the paper's
        point press of the node.
    """

    def __init__(self, coarse, node=0, *, solver='newton', topology=None, tool_radius=0.0):
        self.coarse = coarse
        self.tool_radius = float(tool_radius)
        self.solver = solver
        self.node = int(node)
        self.kh = float(coarse.node_kh[node])
        self.km = float(np.mean(coarse.edge_km))
        self.element_size = coarse.element_size()
        self.direction = -coarse.vertex_normals()[node]
        self.topology = topology or Topology(coarse.node_rest, coarse.tri_nodes)
        self._coarse_problem = coarse_press(coarse, node, self.tool_radius, solver=solver)
        self.held = footprint(coarse, node, self.tool_radius) if self.tool_radius else \
            np.array([self.node])
        self._areas = {}

    def area(self, rings):
        """The AreaProblem (a ball's: ball_statics.BallAreaPress) of `rings`-ring
        subdivision around the contact node (a ball's footprint), built once."""
        if rings not in self._areas:
            ref = refine(self.coarse, self.topology,
                         self.topology.ring_triangles(self.held, rings))
            if self.tool_radius:
                self._areas[rings] = BallAreaPress(
                    ref, self.coarse.node_rest[self.node], self.direction, self.tool_radius,
                    self.kh, self.km, pin=self.node, kappa=self._coarse_problem.kappa)
            else:
                self._areas[rings] = AreaProblem(ref, self.node, self.direction, self.kh,
                                                 self.km, solver=self.solver)
        return self._areas[rings]

    def coarse_force(self, x_over_l, progress=None):
        """Fc at each x / L [N] (paper Figure 5); a failed solve is raised as SolveError
        naming the node and x / L. `progress(0, x)` is called after each."""
        out = []
        for x in x_over_l:
            try:
                out.append(self._coarse_problem.force(x * self.element_size))
            except StaticsError as exc:
                raise SolveError(f'coarse mesh, node {self.node}, x/L = {x:g}: {exc}') \
                    from None
            if progress is not None:
                progress(0, float(x))
        return np.array(out)

    def solve_fixed_ratio(self, rings, depth, target, q, guess=1.0):
        """K'h / Kh with K'm = q K'h that reproduces `target` [N] at `depth` [m]."""
        law = AreaLaw(0.0, 1.0, 0.0, q * self.kh / self.km)
        return self.area(rings).find(depth, target, law, guess, low=1e-4, high=1e4)

    def solve_km(self, rings, depth, target, kh_area, guess=1.0):
        """K'm / Km with K'h = kh_area that reproduces `target` [N] at `depth` [m]."""
        law = AreaLaw(kh_area / self.kh, 0.0, 0.0, 1.0)
        return self.area(rings).find(depth, target, law, guess, low=1e-6, high=1e4)

    def run(self, x_over_l, *, rings=(1, 2), ratios=None, methods=('fixed_ratio',),
            unchanged=False, progress=None):
        """Calibrate on the grid `x_over_l`.

        Parameters
        ----------
        rings : sequence of int
        ratios : sequence of float or None
            Values of q = K'm / K'h for `fixed_ratio` (default just Km / Kh).
        methods : sequence of str
            Any of 'fixed_ratio', 'eq5', 'kh_unchanged'.
        unchanged : bool
            Also record the subdivided mesh's force with unchanged constants.
        progress : callable, optional
            progress(rings, x / L) after each point solved (rings 0: the coarse press).
        """
        grid = np.asarray(x_over_l, dtype=np.float64)
        ratios = [self.km / self.kh] if ratios is None else list(ratios)
        fc = self.coarse_force(grid, progress)
        out = Calibration(x_over_l=grid, element_size=self.element_size, coarse_force=fc)
        for k in rings:
            area = self.area(k)
            n, n_prime = area.refinement.n_area_coarse, area.refinement.n_area_fine
            out.n_area[k] = (n, n_prime)
            if unchanged:
                forces = []
                for x in grid:
                    forces.append(area.force_with(x * self.element_size, self.kh, self.km))
                    if progress is not None:
                        progress(k, float(x))
                out.unchanged_force[k] = np.array(forces)
            if 'fixed_ratio' in methods:
                for q in ratios:
                    out.fixed_ratio[(k, q)] = self._sweep(
                        grid, fc, lambda d, f, g, q=q, k=k: self.solve_fixed_ratio(
                            k, d, f, q, g), lambda s, q=q: (s, q * s * self.kh / self.km),
                        what=('fixed_ratio', k, q), reasons=out.no_solution,
                        progress=progress)
            if 'eq5' in methods:
                kh5 = self.kh * n / n_prime
                out.eq5[k] = self._sweep(
                    grid, fc, lambda d, f, g, k=k: self.solve_km(k, d, f, kh5, g),
                    lambda s: (n / n_prime, s), what=('eq5', k), reasons=out.no_solution,
                    tolerate=True, progress=progress)
            if 'kh_unchanged' in methods:
                out.kh_unchanged[k] = self._sweep(
                    grid, fc, lambda d, f, g, k=k: self.solve_km(k, d, f, self.kh, g),
                    lambda s: (1.0, s), what=('kh_unchanged', k), reasons=out.no_solution,
                    tolerate=True, progress=progress)
        out.provenance = {
            'contact_node': self.node, 'element_size': self.element_size,
            **({'tool_radius': self.tool_radius} if self.tool_radius else {}),
            'coarse_nodes': int(self.coarse.n_nodes), 'rings': list(rings),
            'ratio_km_over_kh': [float(q) for q in ratios],
            'force_tolerance': f'brentq rtol {ROOT_RTOL:g} on K; statics imbalance '
                               f'{FORCE_RTOL:g} of the largest spring force, at least '
                               f'{FLOOR_FACTOR:g} round-off floors',
            'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d'),
            'package_version': __version__}
        return out

    def _sweep(self, grid, fc, solve, to_scales, *, what=('fixed_ratio',), reasons=None,
               tolerate=False, progress=None):
        """Solve each grid point, continuing from the previous root; NaN where none.

        `what` = (method, rings[, q]) names the sweep in errors and in `reasons`, which
        collects {what: {x / L: why there is no solution}}. A failed equilibrium solve is
        raised as SolveError naming the method, ring count and x / L, unless `tolerate`:
        the report's eq. 5 and K'h-unchanged sweeps search K'm over eight decades, where an
        extreme tissue meets meshes no solver can balance (K'm / K'h of 1e8: an
        inextensible membrane on nothing), and such a point is NaN with that reason.
        """
        kh_s, km_s = np.full(len(grid), np.nan), np.full(len(grid), np.nan)
        guess = 1.0
        label = ', '.join([f'{what[1]} rings' if len(what) > 1 else '', what[0]] +
                          [f'q = {v:g}' for v in what[2:]]).lstrip(', ')
        for i, x in enumerate(grid):
            if progress is not None and i:
                progress(what[1], float(grid[i - 1]))
            try:
                s = solve(x * self.element_size, fc[i], guess)
            except NoSolution as exc:
                if reasons is not None:
                    reasons.setdefault(what, {})[float(x)] = str(exc)
                continue
            except StaticsError as exc:
                if not tolerate:
                    raise SolveError(f'{label}, node {self.node}, x/L = {x:g}: {exc}') \
                        from None
                if reasons is not None:
                    reasons.setdefault(what, {})[float(x)] = f'equilibrium not found: {exc}'
                continue
            guess = s
            kh_s[i], km_s[i] = to_scales(s)
        if progress is not None and len(grid):
            progress(what[1], float(grid[-1]))
        return kh_s, km_s


def check_force(calibrator, rings, x_over_l, kh_scale, km_scale):
    """Force of the subdivided mesh with the given scales, solved afresh [N] (for tests)."""
    return check_forces(calibrator, rings, [(x_over_l, kh_scale, km_scale)])[0]


def check_forces(calibrator, rings, points):
    """Forces [N] of the subdivided mesh at `points` [(x / L, K'h / Kh, K'm / Km), ...], each
    solved on a fresh copy of the mesh (none of the calibration's solutions is reused), the
    points in order, each started from the last's equilibrium."""
    area = calibrator.area(rings)
    mesh = area.refinement.mesh.copy()
    if calibrator.tool_radius:
        fresh = BallPress(mesh, calibrator.coarse.node_rest[calibrator.node],
                          calibrator.direction, calibrator.tool_radius, pin=calibrator.node,
                          kappa=area.kappa)
    else:
        fresh = PressProblem(mesh, calibrator.node, calibrator.direction,
                             solver=calibrator.solver)
    out = []
    for x_over_l, kh_scale, km_scale in points:
        area.refinement.scale_area(kh_scale, km_scale, mesh=fresh.mesh)
        out.append(fresh.force(x_over_l * calibrator.element_size))
    return out


def lut_entry(calibration, rings_list, q):
    """The tissue-file table of one scene: grid, scales per ring count, provenance."""
    table = {'x_over_l': [float(x) for x in calibration.x_over_l]}
    for k in rings_list:
        kh, km = calibration.fixed_ratio[(k, q)]
        if not np.isfinite(kh).all():
            bad = float(calibration.x_over_l[np.argmax(~np.isfinite(kh))])
            raise NoSolution(f'{k}-ring calibration has no solution at x/L = {bad:g}')
        table[f'ring{k}_kh_scale'] = [float(v) for v in kh]
        table[f'ring{k}_km_scale'] = [float(v) for v in km]
    table['provenance'] = dict(calibration.provenance, method='fixed_ratio',
                               ratio_km_over_kh=float(q))
    return table



class ShapeReference:
    """The globally subdivided mesh, calibrated for force with q = Km / Kh: the reference
    deformation against which a local subdivision's shape is measured (beyond the paper)."""

    def __init__(self, calibrator):
        self.cal = calibrator
        topo = calibrator.topology
        ref = refine(calibrator.coarse, topo, np.ones(len(topo.faces), dtype=bool))
        self.area = AreaProblem(ref, calibrator.node, calibrator.direction, calibrator.kh,
                                calibrator.km, solver=calibrator.solver)
        self._cache = {}

    def displacement(self, x_over_l, target_force):
        """Displacement field (N_global, 3) [m] of the calibrated global mesh at x / L."""
        key = round(float(x_over_l), 12)
        if key not in self._cache:
            cal = self.cal
            depth = x_over_l * cal.element_size
            q = cal.km / cal.kh
            law = AreaLaw(0.0, 1.0, 0.0, q * cal.kh / cal.km)
            s = self.area.find(depth, target_force, law, 1.0, low=1e-4, high=1e4)
            self.area.set_constants(s * cal.kh, q * s * cal.kh)
            pos = self.area.solve(depth)
            self._cache[key] = pos - self.area.mesh.node_rest
        return self._cache[key]


def shape_error(calibrator, reference, rings, x_over_l, target_force, kh_scale, km_scale):
    """RMS difference of the area's displacement from the global reference, over x [-].

    Compared on the fine nodes of the local area (they exist in both meshes, same keys).
    """
    area = calibrator.area(rings)
    depth = x_over_l * calibrator.element_size
    area.set_constants(kh_scale * calibrator.kh, km_scale * calibrator.km)
    u_local = area.solve(depth) - area.mesh.node_rest
    u_ref = reference.displacement(x_over_l, target_force)
    nodes = area.refinement.area_nodes
    keys = area.refinement.keys[nodes]
    ref_index = np.searchsorted(reference.area.refinement.keys, keys)
    diff = u_local[nodes] - u_ref[ref_index]
    return float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))) / depth)


def choose_ratio_for_shape(calibrator, rings, x_over_l, candidates, *, reference=None):
    """q = K'm / K'h among `candidates` whose force-calibrated table best keeps the shape.

    Each candidate is calibrated for force (fixed_ratio); its shape error is the mean of
    `shape_error` over the grid. Returns (best q, {q: (kh_scale, km_scale, shape errors)}).
    """
    reference = reference or ShapeReference(calibrator)
    grid = np.asarray(x_over_l, dtype=np.float64)
    fc = calibrator.coarse_force(grid)
    results = {}
    for q in candidates:
        kh_s, km_s = calibrator._sweep(
            grid, fc, lambda d, f, g, q=q: calibrator.solve_fixed_ratio(rings, d, f, q, g),
            lambda s, q=q: (s, q * s * calibrator.kh / calibrator.km))
        errors = np.array([shape_error(calibrator, reference, rings, x, f, a, b)
                           if np.isfinite(a) else np.nan
                           for x, f, a, b in zip(grid, fc, kh_s, km_s)])
        results[q] = (kh_s, km_s, errors)
    best = min(results, key=lambda q: np.nanmean(results[q][2]))
    return best, results
