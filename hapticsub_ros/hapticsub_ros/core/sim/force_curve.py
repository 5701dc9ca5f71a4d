"""The simulation's side of the local force model (core/local_model.py): the coarse mesh's
static force curve Fc(d) of a contact node and its slope, the model's stiffness k = dFc/dd
(paper section 3.2.1: the curve the calibration matches), and `model_of`, the model of one
step's answer.

The curve is computed once per scene (the calibration's static press, seconds) and kept in
the disk cache (core/files/disk_cache.py) under the mesh's digest.
"""
import numpy as np

from hapticsub_ros.core.local_model import KIND_GRASP, LocalForceModel


class ForceCurve:
    """The static force against depth of one contact node, Fc(d), and its slope.

    Built from samples (depth [m], force [N]) with Fc(0) = 0; the slope comes from a cubic
    spline through them, tabulated on a fine grid so that a lookup is a few float
    operations. Beyond the last sample the last slope holds.
    """

    def __init__(self, depths, forces, *, points=2001):
        from scipy.interpolate import CubicSpline
        d = np.concatenate([[0.0], np.asarray(depths, dtype=np.float64)])
        f = np.concatenate([[0.0], np.asarray(forces, dtype=np.float64)])
        if np.any(np.diff(d) <= 0) or not np.isfinite(f).all():
            raise ValueError('force curve samples must have increasing depths and finite '
                             'forces')
        spline = CubicSpline(d, f)
        grid = np.linspace(0.0, float(d[-1]), points)
        self._tabulate(float(d[-1]), spline(grid), spline(grid, 1))

    def _tabulate(self, depth_max, forces, slopes):
        self.depth_max = depth_max
        self.grid = np.linspace(0.0, depth_max, len(forces))
        self.forces, self.slopes = np.asarray(forces, float), np.asarray(slopes, float)
        self._step = depth_max / (len(forces) - 1)
        self._slopes = self.slopes.tolist()
        self._forces = self.forces.tolist()

    @classmethod
    def tabulated(cls, depth_max, forces, slopes):
        """The curve from its tabulated grid (what `of_node` keeps): no spline, no scipy."""
        curve = cls.__new__(cls)
        if not (depth_max > 0 and len(forces) == len(slopes) >= 2 and
                np.isfinite(forces).all() and np.isfinite(slopes).all()):
            raise ValueError('a tabulated force curve needs a positive depth and finite '
                             'forces and slopes of one length')
        curve._tabulate(float(depth_max), forces, slopes)
        return curve

    def slope(self, depth):
        """dFc/dd at `depth` [N/m] (depth <= 0: the slope at the surface)."""
        if depth <= 0.0:
            return self._slopes[0]
        u = depth / self._step
        i = int(u)
        if i >= len(self._slopes) - 1:
            return self._slopes[-1]
        w = u - i
        return self._slopes[i] * (1.0 - w) + self._slopes[i + 1] * w

    def force(self, depth):
        """Fc(depth) [N]: the static force (0 outside; linear beyond the last sample)."""
        if depth <= 0.0:
            return 0.0
        u = depth / self._step
        i = int(u)
        if i >= len(self._forces) - 1:
            return self._forces[-1] + self._slopes[-1] * (depth - self.depth_max)
        w = u - i
        return self._forces[i] * (1.0 - w) + self._forces[i + 1] * w

    @classmethod
    def of_simulator(cls, sim, node):
        """The curve the simulator's contact at `node` feels: the ball's (`of_ball`) with a
        ball tool, else the point's (`of_node`)."""
        if sim.tool_radius:
            return cls.of_ball(sim.coarse, node, sim.tool_radius)
        return cls.of_node(sim.coarse, node)

    @classmethod
    def of_ball(cls, coarse, node, radius, *, samples=25):
        """The coarse mesh's curve at `node` pressed by a ball of `radius` [m] (core/contact/ball.py)
        along its inward normal to one element size: the calibration's target press
        (core/statics/ball_statics.py, the contact node held at the ball's lowest point), which the
        subdivided area keeps (kept in a file like `of_node`'s, keyed on the radius too)."""
        def press():
            from hapticsub_ros.core.statics.lut_calibration import Calibrator
            grid = np.linspace(0.0, 1.0, samples + 1)[1:]
            calibrator = Calibrator(coarse, node, tool_radius=radius)
            return cls(grid * calibrator.element_size, calibrator.coarse_force(grid))
        key = (_mesh_digest(coarse), int(node), int(samples), float(radius), 'pinned statics')
        return cls._kept('ball_force_curve', key, press)

    @classmethod
    def of_node(cls, coarse, node, *, samples=25):
        """The coarse mesh's curve at `node`, pressed along its inward normal to one
        element size (statics, 0.3-0.6 s on the shipped scenes: computed once a machine and
        kept, core/files/disk_cache.py, keyed on the mesh, its constants and the node)."""
        def press():
            from hapticsub_ros.core.statics.lut_calibration import Calibrator
            grid = np.linspace(0.0, 1.0, samples + 1)[1:]
            calibrator = Calibrator(coarse, node)
            return cls(grid * calibrator.element_size, calibrator.coarse_force(grid))
        return cls._kept('force_curve', (_mesh_digest(coarse), int(node), int(samples)), press)

    @classmethod
    def _kept(cls, kind, key, compute):
        """The curve `compute()` makes, kept as its tabulated grid in a file of `kind` named
        by `key` (core/files/disk_cache.py): a start that reads it imports no scipy (0.45 s)."""
        from hapticsub_ros.core.files import disk_cache
        file = disk_cache.path(kind, key)
        doc = disk_cache.read(file)
        try:
            return cls.tabulated(doc['depth_max_m'], doc['forces_n'], doc['slopes_n_per_m'])
        except (KeyError, TypeError, ValueError):
            pass
        curve = compute()
        disk_cache.write(file, {'depth_max_m': curve.depth_max,
                                'forces_n': curve.forces.tolist(),
                                'slopes_n_per_m': curve.slopes.tolist()})
        return curve


def _mesh_digest(coarse, *extra):
    """A hash of a mesh's geometry and spring constants (and `extra` arrays)."""
    from hapticsub_ros.core.files import disk_cache
    law = () if coarse.law.linear else (np.array([coarse.law.home_b, coarse.law.mesh_b]),)
    return disk_cache.array_digest(coarse.node_rest, coarse.tri_nodes, coarse.node_kh,
                                   coarse.edge_nodes, coarse.edge_km, coarse.edge_rest_length,
                                   *extra, *law)


def model_of(sim, curve, tip, force, stamp_ns, instrument=0):
    """The force model of a simulator's answer `force` to the pose `tip` stamped
    `stamp_ns` of `instrument`, from what that step did (the instrument's
    `instruments.StepInfo`: its contact node, grasp and armed filter) and the contact's
    geometry (its tracker's rest surface and reach): at its contact node, or out of contact
    at the nearest node where a contact could start (within its contact range, armed);
    inactive elsewhere."""
    inst = sim.instruments[instrument]
    info, tracker = inst.info, inst.tracker
    node = info.node
    if node < 0:
        near, dist = tracker.nearest(tip)
        if not info.armed or dist > tracker.reach:
            return LocalForceModel(stamp_ns, tip, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                   (0.0, 0.0, 1.0), 0.0, active=False)
        node, force = near, (0.0, 0.0, 0.0)
    n = tracker.normals[node]
    # A ball tool of radius R: the anchor moves out by R along the normal, so that the
    # model's depth n . (s - x) of the ball's centre x is its lowest point's.
    s = tracker.rest[node] + tracker.radius * n
    depth = tracker.depth(node, tip)
    if info.grasped:   # lifted or pressed: the slope at that depth's mirror
        return LocalForceModel(stamp_ns, tip, force, s, n, curve.slope(abs(depth)),
                               kind=KIND_GRASP)
    return LocalForceModel(stamp_ns, tip, force, s, n, curve.slope(depth))
