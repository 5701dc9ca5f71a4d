"""The local force model of the hand's loop, and its passivity controller: what the device
side needs (devices/ imports this, and nothing of the statics).

The simulation answers each pose with a local force model: the force it computed at that pose,
the pose it belongs to, the surface there and the tissue's normal stiffness at that depth.
The device's loop evaluates the model at its own position every tick, so the hand feels
the tissue where the hand is now, not where it was a round trip ago (Adachi et al. 1995,
"intermediate representation"; Mark et al. 1996). Leaving the surface ends the force at
once: the model knows where the surface is.

    F(x) = F0 + k (d(x) - d0) n    for d(x) > 0,    0 otherwise,
    d(x) = n . (s - x)             the depth of x below the surface point s (outward n),

with d0 = max(d(p0), 0), the normal part of F never pulling the hand in. While the
instrument grasps the tissue the model is a spring to the grasped point instead (KIND_GRASP),
pulling as well as pushing:
    F(x) = F0 + k (p0 - x),
and when the grasp opens or slips the hand's loop ramps from the grasp's force to the next
model's over its ramp time (devices/hand.py), never a step. Out of contact the
simulation sends F0 = 0 at the nearest surface node, so the first touch is felt before the
simulation has seen it.

The stiffness k = dFc/dd is the slope of the coarse mesh's static force curve (the curve the
calibration matches, paper section 3.2.1; core/sim/force_curve.py, the simulation's side of the
model), computed once per scene: in an exploratory press
at 20 ms one way, a linear model with the static tangent stiffness tracked the static force
4-10x better than a secant F0/d0 or a slope fitted to the simulation's recent answers (the
final loop's figures: docs/benchmarks/latency.md).

Nothing here imports ROS: the nodes carry `LocalForceModel.to_list()` as a
hapticsub_interfaces/msg/LocalForceModel (nodes/convert.LocalModelBytes) and rebuild it
with `from_list`.
"""
import math

from hapticsub_ros.core.errors import InputError

#: Float64MultiArray label of the layout below; a model with another label is refused. (A
#: shipped regression bag, hapticsub_ros/bags/sweep_hemisphere, carries its models as such
#: arrays under this label.)
LABEL = 'hapticsub_contact_model_v1'

#: The layout of the array, one float64 each (docs/nodes.md).
FIELDS = ('stamp_sec', 'stamp_nanosec',       # the pose this model answers
          'px', 'py', 'pz',                    # that pose's tip position p0 [m]
          'fx', 'fy', 'fz',                    # the simulation's force at p0, F0 [N]
          'sx', 'sy', 'sz',                    # surface point s: the contact node at rest [m]
          'nx', 'ny', 'nz',                    # outward unit normal n there
          'stiffness',                         # k = dFc/dd at d0 [N/m]
          'active')                            # the message's kind: 1 plane, 2 grasp, 0 none
SIZE = len(FIELDS)
#: The kinds a driver renders (LocalForceModel.msg's KIND_*); any other is refused.
KIND_NONE, KIND_PLANE, KIND_GRASP = 0, 1, 2
KINDS = (KIND_NONE, KIND_PLANE, KIND_GRASP)
_VECTORS = ('position', 'force', 'anchor', 'normal')   # the message's fields FIELDS[2:14]


def duration(seconds):
    """(sec, nanosec) of a builtin_interfaces/Duration of `seconds` >= 0 (the validity)."""
    return divmod(int(round(seconds * 1e9)), 1_000_000_000) if seconds else (0, 0)


def message_values(m):
    """(FIELDS values, valid_for [s]) of a hapticsub_interfaces/msg/LocalForceModel object,
    by field name (rclpy's generated class or rosbags' alike)."""
    return [float(m.header.stamp.sec), float(m.header.stamp.nanosec),
            *(float(getattr(getattr(m, v), a)) for v in _VECTORS for a in 'xyz'),
            float(m.stiffness), float(m.kind)], m.valid_for.sec + m.valid_for.nanosec * 1e-9


class LocalForceModel:
    """One local force model (see the module text). All plain floats: evaluated at 1 kHz."""

    __slots__ = ('stamp_ns', 'p', 'force', 's', 'n', 'stiffness', 'active', 'depth0',
                 'valid_for_s', 'kind')

    def __init__(self, stamp_ns, p, force, s, n, stiffness, active=True, valid_for_s=0.0,
                 kind=None):
        self.stamp_ns = int(stamp_ns)
        self.p = tuple(float(v) for v in p)
        self.force = tuple(float(v) for v in force)
        self.s = tuple(float(v) for v in s)
        self.n = tuple(float(v) for v in n)
        self.stiffness = float(stiffness)
        # KIND_*: `active` alone says plane (True) or none (False).
        self.kind = int(kind) if kind is not None else KIND_PLANE if active else KIND_NONE
        self.active = self.kind != KIND_NONE
        # How long after its arrival the model may be rendered [s]; 0: the driver's own
        # timeout (the driver keeps the shorter of the two).
        self.valid_for_s = float(valid_for_s)
        self.depth0 = max(0.0, self.depth(*self.p))

    def depth(self, x, y, z):
        """Depth of (x, y, z) below the surface plane at s [m] (negative: outside)."""
        s, n = self.s, self.n
        return (s[0] - x) * n[0] + (s[1] - y) * n[1] + (s[2] - z) * n[2]

    def force_at(self, x, y, z):
        """The model's force on the hand at (x, y, z) [N]: (fx, fy, fz)."""
        if not self.active:
            return 0.0, 0.0, 0.0
        if self.kind == KIND_GRASP:     # a spring to the grasped point: it pulls too
            k, p, f = self.stiffness, self.p, self.force
            return f[0] + k * (p[0] - x), f[1] + k * (p[1] - y), f[2] + k * (p[2] - z)
        d = self.depth(x, y, z)
        if d <= 0.0:
            return 0.0, 0.0, 0.0
        n, f = self.n, self.force
        extra = self.stiffness * (d - self.depth0)
        fx, fy, fz = f[0] + extra * n[0], f[1] + extra * n[1], f[2] + extra * n[2]
        # Unilateral: the tissue pushes the hand out, it never pulls it in.
        pull = fx * n[0] + fy * n[1] + fz * n[2]
        if pull < 0.0:
            fx, fy, fz = fx - pull * n[0], fy - pull * n[1], fz - pull * n[2]
        return fx, fy, fz

    def to_list(self):
        """The Float64MultiArray data (FIELDS order)."""
        sec, nanosec = divmod(self.stamp_ns, 1_000_000_000)
        return [float(sec), float(nanosec), *self.p, *self.force, *self.s, *self.n,
                self.stiffness, float(self.kind)]

    @classmethod
    def from_list(cls, values, label=LABEL, valid_for_s=0.0):
        """A model from FIELDS values; InputError naming what is wrong (a wrong label or
        length, a non-finite value, a kind other than KIND_NONE, KIND_PLANE, KIND_GRASP, a normal
        that is not a unit vector, a negative stiffness or validity): the caller drops it
        and counts it."""
        if label != LABEL:
            raise InputError(f'force model label {label!r}, expected {LABEL!r}')
        if len(values) != SIZE:
            raise InputError(f'force model of {len(values)} values, expected {SIZE}')
        v = [float(x) for x in values]
        for name, x in zip(FIELDS, v):
            if not math.isfinite(x):
                raise InputError(f'force model field {name!r} is {x}')
        n = v[11:14]
        if abs(math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) - 1.0) > 1e-6:
            raise InputError(f'force model normal {n} is not a unit vector')
        if v[14] < 0.0:
            raise InputError(f'force model stiffness {v[14]} is negative')
        if v[0] < 0 or not 0 <= v[1] < 1e9:
            raise InputError(f'force model stamp {v[0]}, {v[1]} is not a time')
        if v[15] not in KINDS:
            raise InputError(f'force model kind {v[15]:g} is not one this driver renders')
        if not (valid_for_s >= 0.0 and math.isfinite(valid_for_s)):
            raise InputError(f'force model valid_for {valid_for_s} s is not a duration')
        return cls(int(v[0]) * 1_000_000_000 + int(v[1]), v[2:5], v[5:8], v[8:11], n, v[14],
                   v[15] != KIND_NONE, valid_for_s, kind=int(v[15]))


def lowered(f, dx, dy, dz):
    """f minus (dx, dy, dz), lowered at most to zero along f: a contact pushes, it never
    pulls, so damping may take its force down, not reverse it. `f` must not be zero."""
    fx, fy, fz = f
    gx, gy, gz = fx - dx, fy - dy, fz - dz
    along = (gx * fx + gy * fy + gz * fz) / (fx * fx + fy * fy + fz * fz)
    if along < 0.0:
        gx, gy, gz = gx - along * fx, gy - along * fy, gz - along * fz
    return gx, gy, gz


class Passivity:
    """A passivity observer and controller (Hannaford and Ryu 2002) on the hand's port.

    The observer sums the energy the device gave the hand, W = sum F_k . (x_{k+1} - x_k),
    with the force that was actually commanded. A passive environment never gives more than
    it took: W <= 0. When W > 0 the controller adds damping on the next force, F - b v with
    b = W / (|v|^2 dt) (bounded by `max_damping`), which takes the excess back within the
    step if the hand keeps its velocity. It only lowers a contact force, down to zero along
    its direction, never reverses it (a contact does not pull); what it could not take is
    still owed, so W returns to zero or below as the hand moves.

    Parameters
    ----------
    max_damping : float
        Largest damping the controller adds [N s/m] (a real device's limit of stable
        damping; a PHANTOM Omni's is about 5-10 N s/m at 1 kHz).
    """

    def __init__(self, *, max_damping=5.0):
        self.max_damping = float(max_damping)
        self.energy = 0.0          # W: energy given to the hand so far [J], always finite
        self.active_steps = 0
        self.refused = 0           # samples refused by `observe` (not finite)
        self._x = None
        self._t = None
        self._f = (0.0, 0.0, 0.0)
        self._v = (0.0, 0.0, 0.0)

    def reset(self):
        """Forget the port's history (a new session)."""
        self.__init__(max_damping=self.max_damping)

    def observe(self, t_s, x, y, z):
        """Take the device position at t_s [s]: adds the last force's work to W. A sample
        whose position, velocity or work is not finite is refused and counted in
        `refused` (W and the last position stay as they were): W is always finite."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and
                math.isfinite(t_s)):
            self.refused += 1
            return
        v = (0.0, 0.0, 0.0)
        energy = self.energy
        if self._x is not None:
            dx, dy, dz = x - self._x[0], y - self._x[1], z - self._x[2]
            f = self._f
            energy += f[0] * dx + f[1] * dy + f[2] * dz
            dt = t_s - self._t
            if dt > 0.0:
                v = (dx / dt, dy / dt, dz / dt)
            if not (math.isfinite(energy) and math.isfinite(v[0] * v[0] + v[1] * v[1] +
                                                            v[2] * v[2])):
                self.refused += 1
                return
        self.energy, self._v = energy, v
        self._x = (x, y, z)
        self._t = t_s

    def control(self, fx, fy, fz, dt):
        """The force to command given the model's (fx, fy, fz) and the step dt [s]."""
        if self.energy <= 0.0:
            return fx, fy, fz
        vx, vy, vz = self._v
        v2 = vx * vx + vy * vy + vz * vz
        if v2 <= 0.0 or dt <= 0.0:
            return fx, fy, fz
        f2 = fx * fx + fy * fy + fz * fz
        if f2 == 0.0:
            return fx, fy, fz      # free space renders nothing: nothing to take back there
        b = min(self.energy / (v2 * dt), self.max_damping)
        self.active_steps += 1
        # What it could not take (a contact force lowered only to zero) stays owed.
        return lowered((fx, fy, fz), b * vx, b * vy, b * vz)

    def commanded(self, fx, fy, fz):
        """The force that was actually sent (after the clamp and the rate limit); a
        non-finite one (never sent: ForceCommand drops it) does no work."""
        finite = math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)
        self._f = (fx, fy, fz) if finite else (0.0, 0.0, 0.0)
