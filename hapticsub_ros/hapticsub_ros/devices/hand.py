"""The hand's force loop: from what the simulation sent to the force the device renders.

`HandForce.update(now_ns, position)` runs once per device tick (the node's timer, or the
device's own servo loop). It never waits on the network: it reads the last model (or
wrench) the node handed over, evaluates it, and passes the result through the passivity
controller and the safety chain of `ForceCommand` (clamp, rate limit, stale ramp,
enable_force).

- `local` (default): the force of the last force model at the device's position now
  (core/local_model.py). The model's age is what counts as stale: a model older than the
  timeout (or the model's own validity, when it is shorter) ramps out like a stale
  wrench. Until the first model arrives, wrenches are
  rendered as in `echo` (a simulation that sends no models still works).
- `echo`: the last wrench as it came (no local model; kept for comparison).

Every device sample is checked before the observer or the model sees it (`accept`): a
non-finite position is dropped and counted in `bad_samples`, and the tick renders at the
last finite position (zero force before the first), so one bad reading neither freezes the
force nor poisons the observer's energy.

A grasp (a model of KIND_GRASP) that ends, opened or slipped, is followed by a model of
another kind whose force can be far from the grasp's pull: the loop then goes from the
force it commanded to the new model's linearly over the ramp time (`ForceCommand`'s
ramp_s), like a stale model's ramp, never as a step.
"""
import math
import threading

from hapticsub_ros.core.choices import FORCE_MODES
from hapticsub_ros.core.local_model import KIND_GRASP, Passivity, lowered
from hapticsub_ros.devices.base import blended, finite

MODES = FORCE_MODES


class HandForce:
    """The force loop of one device.

    Parameters
    ----------
    command : ForceCommand
        The safety chain (clamp, rate limit, stale ramp, enable_force).
    mode : str
        What each tick renders (`choices.FORCE_MODES`): 'local' or 'echo'.
    passivity : bool
        Run the passivity observer and controller (core/local_model.Passivity).
    max_damping : float
        Its damping bound [N s/m].
    """

    def __init__(self, command, *, mode='local', passivity=True, max_damping=5.0):
        if mode not in MODES:
            raise ValueError(f"force_model must be one of {', '.join(MODES)}, got {mode!r}")
        self.command = command
        self.mode = mode
        self.passivity = Passivity(max_damping=max_damping) if passivity else None
        self.model = None
        self.wrench = (0.0, 0.0, 0.0)
        self.models = 0
        self.bad_models = 0
        self._lock = threading.Lock()   # the servo thread reads what the node's thread sets
        self._last_ns = None
        self._t0_ns = 0
        self._x = None
        self._release = None   # (start [ns], force then): a grasp's end, ramped out
        self.releases = 0
        self.dropped_positions = 0     # non-finite device positions (`accept`)

    @property
    def bad_samples(self):
        """Device samples dropped: non-finite positions, and those the passivity observer
        refused (a non-finite velocity or energy step)."""
        return self.dropped_positions + (self.passivity.refused if self.passivity else 0)

    def accept(self, position):
        """True for a device position (3,) [m] to use; a non-finite one is counted."""
        if finite(position):
            return True
        self.dropped_positions += 1
        return False

    def set_model(self, model, now_ns):
        """A force model arrived at `now_ns` (used in `local` mode)."""
        self.models += 1
        if self.mode != 'local':
            return
        with self._lock:
            old = self.model
            if old is not None and old.kind == KIND_GRASP and model.kind != KIND_GRASP:
                self._release = (now_ns, self.command._out)
                self.releases += 1
            self.model = model
            self.command.fresh(now_ns, model.valid_for_s)

    def set_wrench(self, force, now_ns):
        """A wrench arrived at `now_ns`: rendered in `echo` mode, and in `local` mode as long
        as no force model has come (a simulation that sends none: the wrench as it
        came, rather than nothing)."""
        fx, fy, fz = (float(v) for v in force)
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self.command.dropped += 1
            return
        with self._lock:
            self.wrench = (fx, fy, fz)
            if self.mode == 'echo' or self.model is None:
                self.command.fresh(now_ns)

    def update(self, now_ns, position):
        """The force to render now [N] (3,), for the device at `position` [m]; a
        non-finite position is dropped (`accept`): the last finite one stands for it."""
        if not self.accept(position):
            if self._x is None:
                self.command.set_target((0.0, 0.0, 0.0))
                return self.command.update(now_ns)
            position = self._x
        x, y, z = float(position[0]), float(position[1]), float(position[2])
        if self._last_ns is None:
            self._t0_ns = now_ns
        dt = 0.0 if self._last_ns is None else (now_ns - self._last_ns) * 1e-9
        t = (now_ns - self._t0_ns) * 1e-9   # from the first tick: ns resolution kept
        self._last_ns = now_ns
        pc = self.passivity
        if pc is not None:
            pc.observe(t, x, y, z)
        last, self._x = self._x, (x, y, z)
        with self._lock:
            if self.mode == 'local':
                model = self.model
                f = self.wrench if model is None else model.force_at(x, y, z)
                if last is not None and dt > 0.0 and model is not None and any(f):
                    # A spring held over a tick (zero-order hold) gives the hand about
                    # k dt v^2 / 2 a second more than it took: the damping k dt (Colgate's
                    # bound b > k T / 2 with a margin of 2) makes the rendered spring itself
                    # passive, so the controller below only meets what delay and loss do.
                    # With v = dx / dt the damping force k dt v is k dx.
                    k = model.stiffness
                    f = lowered(f, k * (x - last[0]), k * (y - last[1]), k * (z - last[2]))
                if self._release is not None:
                    f = self._released(f, now_ns)
            else:
                f = self.wrench
            if pc is not None:
                f = pc.control(f[0], f[1], f[2], dt)
            self.command.set_target(f)
            out = self.command.update(now_ns)
        if pc is not None:
            pc.commanded(float(out[0]), float(out[1]), float(out[2]))
        return out

    def _released(self, f, now_ns):
        """`f` blended from the force commanded when a grasp ended, over the ramp time."""
        start, held = self._release
        out = blended(f, held, now_ns - start, self.command.ramp_ns)
        if out is None:
            self._release = None
            return f
        return out

    @property
    def energy(self):
        """Energy given to the hand so far [J] (passivity observer; nan without it)."""
        return self.passivity.energy if self.passivity is not None else float('nan')


