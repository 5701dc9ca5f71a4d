"""Scripted stylus: deterministic trajectories as functions of time (no hardware).

All positions are in stylus_base [m]; the surface point is `point` with outward normal
`normal`. Time t counts from the first read [s]. With a ball tool of `tool_radius` R the
position is the ball's centre, R above the point whose depth the script gives (the ball's
lowest point).
- press: hover `approach` above the surface, move down to `depth` below it in `ramp_s`,
  hold `hold_s`, come back up in `ramp_s`, hover `idle_s`; then finished.
- sweep: start above the surface, go down to `depth`, slide `sweep_length` along
  `direction` (over a sphere of `surface_radius` when given, so the depth stays constant),
  come back up.
- poke: the depth swings between -approach and `depth` as a raised cosine of frequency
  `frequency_hz` for `cycles` cycles, then hovers `idle_s`.
- random_walk: the press profile lasting `duration_s`; while down, a seeded random walk of
  the tangential position within `walk_radius`, `walk_step` per millisecond.
- grasp: down to `depth` in `ramp_s`, the first button closes (GRASP_SETTLE_S later), the
  tip lifts to `lift` above the surface (default: `depth`) in `ramp_s`, holds `hold_s`, the
  button opens, the tip hovers there `idle_s`; then finished.
"""
import numpy as np

from hapticsub_ros.core.errors import InputError, shown
from hapticsub_ros.devices.base import StylusSample

TRAJECTORIES = ('press', 'sweep', 'poke', 'random_walk', 'grasp')
GRASP_SETTLE_S = 0.1    # the grasp trajectory's pause at depth, the button closing halfway
# What a scene's `device` block may set, and the values where it does not: the same for the
# device driver, offline sessions and the demo (ScriptedStylus.for_scene).
SCENE_DEFAULTS = {'trajectory': 'press', 'depth': 0.015, 'ramp_s': 1.0, 'hold_s': 1.0}


def scene_defaults(scene):
    """`trajectory`, `depth` [m], `ramp_s`, `hold_s` [s] of `scene`'s scripted stylus: its
    `device` block's values, the package's defaults elsewhere (`scene` None: all defaults)."""
    device = scene.device if scene is not None else {}
    out = {}
    for k, v in SCENE_DEFAULTS.items():
        value = device.get(k, v)
        if isinstance(value, bool) or not isinstance(value, str if isinstance(v, str)
                                                     else (int, float)):
            raise InputError(f"{scene.path or scene.name}: key 'scene.device.{k}' must be "
                             f'{"a string" if isinstance(v, str) else "a number"}, '
                             f'got {shown(value)}')
        out[k] = type(v)(value)
    return out


def scene_arguments(scene, press_at=None, **overrides):
    """Keyword arguments of `scene`'s ScriptedStylus, JSON-able (the force loop's process
    builds the stylus from them): at the contact node (or at `press_at`, (3,) [m], a point
    on the rest surface: along the normal of the rest vertex nearest to it), along its
    outward normal, over the hemisphere's sphere when the scene is one; `overrides` whose
    value is None are not given. `scene` None: at the origin (or `press_at`) with normal +z,
    on a plane. InputError for a `press_at` off the surface."""
    from hapticsub_ros.core.surface.mesh import vertex_normals
    args = scene_defaults(scene)
    args.update({k: v for k, v in overrides.items() if v is not None})
    point, normal, radius = np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0
    if press_at is not None:
        point = np.asarray(press_at, dtype=np.float64)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise InputError(f'press_at_m must be 3 finite numbers [m], got {press_at!r}')
    if scene is not None:
        v, f = scene.build_vertices_faces()
        node = scene.contact_node if press_at is None else _on_surface(scene, v, f, point)
        normal = vertex_normals(v, f)[node]
        if press_at is None:
            point = v[node]
        if scene.geometry['type'] == 'hemisphere':
            radius = float(scene.geometry.get('radius', 0.1))
    args.setdefault('sweep_length', float(np.clip(4 * args['depth'] + 0.04, 0.0, 0.1)))
    args.setdefault('tool_radius', scene.tool_radius if scene is not None else 0.0)
    return dict(args, point=np.asarray(point, dtype=float).tolist(),
                normal=np.asarray(normal, dtype=float).tolist(), surface_radius=radius)


def _on_surface(scene, v, f, point):
    """The rest vertex nearest to `point`; InputError when `point` lies further than half
    an edge from the rest surface along that vertex's normal, or further than two edges
    from the vertex (off the surface, not a place to press)."""
    from hapticsub_ros.core.surface.mesh import edges_of, vertex_normals
    node = int(np.argmin(np.linalg.norm(v - point, axis=1)))
    edges = edges_of(np.asarray(f))
    edge = float(np.median(np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)))
    off = abs(float(vertex_normals(v, f)[node] @ (point - v[node])))
    if np.linalg.norm(point - v[node]) > 2 * edge or off > 0.5 * edge:
        raise InputError(f"press_at_m {point.tolist()} is not on the rest surface of scene "
                         f"'{scene.name}' ({off * 1e3:.1f} mm off it at the nearest node)")
    return node


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


class ScriptedStylus:
    """A StylusBackend that plays a trajectory; commanded forces are recorded, not rendered."""

    def __init__(self, trajectory='press', *, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0),
                 depth=0.015, approach=0.005, ramp_s=1.0, hold_s=1.0, idle_s=0.3,
                 direction=(1.0, 0.0, 0.0), sweep_length=0.06, surface_radius=0.0,
                 frequency_hz=1.0, cycles=3, walk_radius=0.01, walk_step=2e-5, seed=0,
                 duration_s=3.0, tool_radius=0.0, lift=None):
        if trajectory not in TRAJECTORIES:
            raise InputError(f'trajectory must be one of {TRAJECTORIES}, got {trajectory!r}')
        self.trajectory = trajectory
        self.point = np.asarray(point, dtype=np.float64)
        self.normal = _unit(normal)
        d = np.asarray(direction, dtype=np.float64)
        self.direction = _unit(d - (d @ self.normal) * self.normal)
        self.depth, self.approach = float(depth), float(approach)
        self.lift = self.depth if lift is None else float(lift)
        self.ramp_s, self.hold_s, self.idle_s = float(ramp_s), float(hold_s), float(idle_s)
        self.sweep_length = float(sweep_length)
        self.surface_radius = float(surface_radius)
        self.tool_radius = float(tool_radius)
        self.frequency_hz, self.cycles = float(frequency_hz), int(cycles)
        self.walk_radius, self.walk_step = float(walk_radius), float(walk_step)
        self.seed = int(seed)
        self.duration_s = self._duration(float(duration_s))
        self._t0 = None
        self._done = False
        self._walk = None
        self.forces = []

    @classmethod
    def for_scene(cls, scene, **overrides):
        """The scripted stylus of `scene` (a Scene, or a name or path to load), with
        `overrides` of its keyword arguments (None: not given); see `scene_arguments`."""
        if isinstance(scene, str):
            from hapticsub_ros.core.files.config import load_scene
            scene = load_scene(scene)
        return cls(**scene_arguments(scene, **overrides))

    def _duration(self, duration_s):
        if self.trajectory == 'poke':
            return self.cycles / self.frequency_hz + self.idle_s
        if self.trajectory == 'random_walk':
            self.hold_s = max(0.0, duration_s - 2 * self.ramp_s - self.idle_s)
        if self.trajectory == 'grasp':
            return 2 * self.ramp_s + GRASP_SETTLE_S + self.hold_s + self.idle_s
        return 2 * self.ramp_s + self.hold_s + self.idle_s

    def buttons_at(self, t):
        """The buttons at time t: the grasp trajectory closes the first one from halfway
        through its pause at depth until the end of its hold above the surface."""
        if self.trajectory != 'grasp':
            return (0, 0)
        close = self.ramp_s + 0.5 * GRASP_SETTLE_S
        return (1, 0) if close <= t < 2 * self.ramp_s + GRASP_SETTLE_S + self.hold_s \
            else (0, 0)

    def depth_at(self, t):
        """Signed depth of the tip below the surface at time t [m] (negative: above)."""
        up = -self.approach
        if self.trajectory == 'grasp':
            r, down = self.ramp_s, self.ramp_s + GRASP_SETTLE_S
            if t < r:
                return up + (self.depth - up) * t / r
            if t < down:
                return self.depth
            return self.depth - (self.depth + self.lift) * min(1.0, (t - down) / r)
        if self.trajectory != 'poke':
            r, h = self.ramp_s, self.hold_s
            if t < r:
                return up + (self.depth - up) * t / r
            if t < r + h:
                return self.depth
            if t < 2 * r + h:
                return self.depth + (up - self.depth) * (t - r - h) / r
            return up
        if self.trajectory == 'poke':
            if t * self.frequency_hz >= self.cycles:
                return up
        return up + (self.depth - up) * 0.5 * (1 - np.cos(2 * np.pi * self.frequency_hz * t))

    def tangential_at(self, t):
        """Tangential travel along the surface at time t [m]."""
        if self.trajectory == 'sweep':
            r, h = self.ramp_s, self.hold_s
            s = min(max((t - r) / h, 0.0), 1.0)
            return (s - 0.5) * self.sweep_length * self.direction
        if self.trajectory == 'random_walk':
            return self._walk_at(min(max(t - self.ramp_s, 0.0), self.hold_s))
        return np.zeros(3)

    def _walk_at(self, t):
        k = int(t * 1000)
        if self._walk is None or k >= len(self._walk):
            n = max(k + 1, 2 * (0 if self._walk is None else len(self._walk)), 1000)
            rng = np.random.default_rng(self.seed)
            side = np.cross(self.normal, self.direction)
            steps = rng.standard_normal((n, 2)) * self.walk_step
            pos = np.zeros(3)
            walk = np.zeros((n, 3))
            for i in range(n):
                pos = pos + steps[i, 0] * self.direction + steps[i, 1] * side
                norm = np.linalg.norm(pos)
                if norm > self.walk_radius:
                    pos = pos * (self.walk_radius / norm)
                walk[i] = pos
            self._walk = walk
        return self._walk[k]

    def position_at(self, t):
        """Tip position at time t [s] in stylus_base [m] (a ball's centre)."""
        depth = self.depth_at(t) - self.tool_radius
        tangent = self.tangential_at(t)
        if self.surface_radius > 0.0 and np.any(tangent):
            # Follow a sphere of that radius whose top is `point`: keep the depth constant.
            centre = self.point - self.surface_radius * self.normal
            angle = np.linalg.norm(tangent) / self.surface_radius
            axis_dir = tangent / np.linalg.norm(tangent)
            radial = np.cos(angle) * self.normal + np.sin(angle) * axis_dir
            return centre + (self.surface_radius - depth) * radial
        return self.point + tangent - depth * self.normal

    def read(self, now_ns):
        """The scripted sample at `now_ns`; None after the trajectory has finished."""
        if self._t0 is None:
            self._t0 = now_ns
        t = (now_ns - self._t0) * 1e-9
        if t > self.duration_s:
            self._done = True
            return None
        return StylusSample(now_ns, self.position_at(t), buttons=self.buttons_at(t))

    def command_force(self, force):
        """Remember the commanded force (tests and the demo read it)."""
        self.forces.append(np.array(force, dtype=np.float64))
        del self.forces[:-1000]

    def finished(self):
        """True once the trajectory has been played out."""
        return self._done

    def close(self):
        """Nothing to release."""
