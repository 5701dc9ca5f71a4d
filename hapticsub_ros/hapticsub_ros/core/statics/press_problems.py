"""The calibration's press problems: one node of one mesh pushed to a depth, its force, and
(on a subdivided mesh) the area constant that gives a target force (core.lut_calibration
runs them over the grid; its docstring says which solver does what).
"""
import numpy as np
from scipy.optimize import brentq

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.statics.press_newton import BorderedPress, Unconverged
from hapticsub_ros.core.statics.statics import HessianPattern, StaticsError, node_force, solve_static


class NoSolution(HapticsubError, ValueError):
    """No constant in the search range reproduces the coarse force."""


class PressProblem:
    """Static press of one node of one mesh, with warm-started equilibrium solves.

    Parameters
    ----------
    mesh : Mesh
        The mesh at rest (its constants are changed by `set_constants`).
    node : int
        The contact node.
    direction : (3,) array
        Unit push direction (the inward normal of the coarse mesh at the node).
    """

    def __init__(self, mesh, node, direction, *, solver='newton'):
        if solver not in SOLVERS:
            raise ValueError(f'solver must be one of {SOLVERS}, got {solver!r}')
        self.mesh = mesh
        self.node = int(node)
        self.direction = np.asarray(direction, dtype=np.float64)
        self.solver = solver
        self._bordered = None   # press_newton.BorderedPress of this mesh (solver 'newton')
        self._guess = {}
        self._pattern = None   # statics.HessianPattern of this mesh and node, built once
        self.solves = 0

    @property
    def pattern(self):
        """The statics.HessianPattern of this mesh with the node held (built once)."""
        if self._pattern is None:
            free = np.ones(self.mesh.n_nodes, dtype=bool)
            free[self.node] = False
            self._pattern = HessianPattern(self.mesh, np.repeat(free, 3))
        return self._pattern

    def bordered(self):
        """The press_newton.BorderedPress of this problem (built once)."""
        if self._bordered is None:
            self._bordered = BorderedPress(getattr(self, 'refinement', None), self.node,
                                           self.pattern, mesh=self.mesh)
        return self._bordered

    def target(self, depth):
        """The held node's position at `depth` [m]."""
        return self.mesh.node_rest[self.node] + depth * self.direction

    def predicted(self, depth, solved):
        """A start for the equilibrium at `depth` from `solved` (`continued`)."""
        return continued(self.mesh.node_rest, depth, solved)

    def solve(self, depth):
        """Equilibrium positions at `depth` [m] with the current constants, warm-started
        from the last equilibrium at this depth (or one predicted from the depths solved so
        far)."""
        target = self.target(depth)
        key = round(depth, 15)
        x0 = self.predicted(depth, self._guess)
        if self.solver == 'newton':
            try:
                pos = self.bordered().equilibrium(target, self.mesh.node_rest if x0 is None
                                                  else x0)
            except Unconverged:
                pass
            else:
                self._guess[key] = pos
                self.solves += 1
                return pos
        try:
            result = solve_static(self.mesh, [self.node], target[None, :], x0=x0,
                                  pattern=self.pattern)
        except StaticsError:
            # From a start far from this equilibrium (another constant's, another depth's)
            # a very stiff mesh can defeat Newton's method: load in steps from rest.
            result = None
            for frac in (0.125, 0.25, 0.5, 0.75, 1.0):
                start = self.mesh.node_rest[self.node] + frac * depth * self.direction
                result = solve_static(self.mesh, [self.node], start[None, :],
                                      x0=None if result is None else result.pos,
                                      pattern=self._pattern)
        self._guess[key] = result.pos
        self.solves += 1
        return result.pos

    def force(self, depth):
        """Reaction force magnitude [N] at `depth` [m] with the current constants."""
        return float(np.linalg.norm(node_force(self.mesh, self.solve(depth), self.node)))


class AreaProblem(PressProblem):
    """The press on the locally subdivided mesh, with the area's constants as unknowns."""

    def __init__(self, refinement, node, direction, kh, km, *, solver='newton'):
        self.refinement = refinement
        super().__init__(refinement.mesh, node, direction, solver=solver)
        self.kh = kh
        self.km = km
        self._paths = {}        # AreaLaw -> {depth: (s, equilibrium)}
        self.newton_points = 0  # points the bordered Newton solve found
        self.fallbacks = {}     # points left to the bracketing search: {reason: count}

    def find(self, depth, target, law, guess, *, low, high):
        """The scale s of `law` (core.press_newton.AreaLaw) at which the press to `depth`
        [m] needs `target` [N]: Newton's method on the bordered system from the depths
        solved so far, else Brent's search around `guess`. Raises NoSolution when no s in
        [low, high] gives the force, StaticsError when the search's equilibrium fails."""
        key = round(depth, 15)
        path = self._paths.setdefault(law, {})
        if self.solver == 'newton':
            s0, x0 = self._start(depth, path, law, guess)
            if x0 is not None:
                try:
                    out = self.bordered().solve(self.target(depth), target, law, s0, x0,
                                               force_rtol=ROOT_RTOL)
                except Unconverged as exc:
                    why = str(exc).split(' (')[0]
                    self.fallbacks[why] = self.fallbacks.get(why, 0) + 1
                else:
                    if low <= out.s <= high:
                        path[key] = (out.s, out.pos)
                        self._guess[key] = out.pos
                        self.newton_points += 1
                        return out.s
                    self.fallbacks['outside the range'] = \
                        self.fallbacks.get('outside the range', 0) + 1
        s = solve_monotone(lambda v: self.force_with(depth, law.scales(v)[0] * self.kh,
                                                     law.scales(v)[1] * self.km),
                           target, guess, low=low, high=high)
        self.set_constants(law.scales(s)[0] * self.kh, law.scales(s)[1] * self.km)
        path[key] = (s, self.solve(depth))
        return s

    def _start(self, depth, path, law, guess):
        """(s, positions) to start Newton from: extrapolated along `path` where it has two
        depths, else `guess` with the equilibrium at `guess` (solved from the nearest)."""
        key = round(depth, 15)
        if key in path:
            return path[key]
        near = sorted(path, key=lambda d: abs(d - key))[:2]
        if len(near) == 2:
            (s1, _), (s2, _) = path[near[0]], path[near[1]]
            s = s1 + (s1 - s2) * (key - near[0]) / (near[0] - near[1])
            pos = self.predicted(depth, {d: path[d][1] for d in near})
            return (s if s > 0.0 else s1), pos
        self.set_constants(law.scales(guess)[0] * self.kh, law.scales(guess)[1] * self.km)
        try:
            return guess, self.solve(depth)
        except StaticsError:
            return guess, None

    def set_constants(self, kh_area, km_area):
        """K'h on the area's nodes and K'm on its edges [N/m]."""
        self.refinement.scale_area(kh_area / self.kh, km_area / self.km)

    def force_with(self, depth, kh_area, km_area):
        """Force magnitude [N] at `depth` with K'h = kh_area, K'm = km_area."""
        self.set_constants(kh_area, km_area)
        return self.force(depth)


def continued(rest, depth, solved):
    """A start for the equilibrium at `depth` [m] from `solved` ({depth: positions}) of a
    mesh at `rest`: the one at this depth, else the displacement extrapolated linearly from
    the two nearest depths (continuation along the grid), else the nearest one's scaled to
    this depth; None when nothing is solved."""
    key = round(depth, 15)
    if key in solved:
        return solved[key]
    if not solved:
        return None
    near = sorted(solved, key=lambda d: abs(d - key))[:2]
    u1 = solved[near[0]] - rest
    if len(near) == 1 or near[0] == near[1]:
        return rest + u1 * (key / near[0]) if near[0] else rest + u1
    u2 = solved[near[1]] - rest
    return rest + u1 + (u1 - u2) * (key - near[0]) / (near[0] - near[1])


# Brent's method stops within ROOT_RTOL of a sign change of the force residual. The force
# itself is resolved to ~1e-10 (statics.FORCE_RTOL), so a root this much finer than that is
# set by the physics, not by where Brent happened to stop: perturbing the problem at
# round-off then moves the table by ~1e-10, not by the bracket's width.
ROOT_RTOL = 1e-12
SOLVERS = ('newton', 'brent')


def solve_monotone(fn, target, guess, *, low=1e-4, high=1e4, rtol=ROOT_RTOL):
    """Root of fn(s) = target for fn increasing in s > 0, bracketed around `guess`.

    Where the energy is not convex (a buckling membrane) the equilibrium, hence fn, can
    depend on where its solve started: evaluated again, an end of the bracket may change
    sign. Brent's method then refuses the bracket, and bisection on the signs seen goes on
    (every new value decides its own half), to the same tolerance.
    """
    lo, hi = guess / 1.5, guess * 1.5
    f_lo, f_hi = fn(lo) - target, fn(hi) - target
    while f_lo > 0.0 and lo > low:
        lo, f_lo = lo / 3.0, fn(lo / 3.0) - target
    while f_hi < 0.0 and hi < high:
        hi, f_hi = hi * 3.0, fn(hi * 3.0) - target
    if f_lo > 0.0 or f_hi < 0.0:
        raise NoSolution(f'no value in [{low:g}, {high:g}] gives the target force '
                         f'{target:.6g} N (range {f_lo + target:.6g}..{f_hi + target:.6g} N)')
    if f_lo == 0.0 or f_hi == 0.0:
        return lo if f_lo == 0.0 else hi
    try:
        return brentq(lambda s: fn(s) - target, lo, hi, xtol=1e-14, rtol=rtol, maxiter=200)
    except ValueError:
        pass
    while hi - lo > 2.0 * (rtol * hi + 1e-14):
        mid = 0.5 * (lo + hi)
        if fn(mid) - target < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
