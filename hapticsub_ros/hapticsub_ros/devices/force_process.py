"""The hand's force loop in a process of its own: it shares no lock with DDS.

A Fast DDS publish can block for a second after a peer was killed, holding the GIL
(docs/safety.md): no Python thread of the ROS process runs meanwhile, and a force loop
there would hold the force on the hand. So the device driver starts this process, which owns
the device backend and runs `HandForce` (local model or echo, passivity, clamp, rate limit,
stale ramp) at the device's rate. The ROS process only feeds it, through shared memory:

- ROS -> loop: the last force model and wrench (with the time they arrived), the safety
  settings (max_force, timeout, ramp, enable_force), go (a finite script starts), stop.
- loop -> ROS: every stylus sample (a ring), the commanded force, counters.

One clock judges staleness: CLOCK_MONOTONIC (`time.monotonic_ns`), system-wide on Linux,
so the arrival stamp the ROS process writes and the loop's tick compare directly. Neither a
peer (`use_sim_time`, `/clock`) nor NTP moves it; the node's ROS clock never enters the
loop. Sample stamps (the poses' header stamps) and the force log's times are wall time
read once at the loop's start and carried on by the monotonic clock (`SteadyWall`): a
later step of the wall clock neither reorders the poses nor moves the loop.

Each record is written under a sequence number (odd while written, a seqlock), so a reader
never takes half of one. If the ROS process stalls, the model it last wrote grows old and
the loop ramps the force out within timeout + ramp, at its own rate; if the ROS process
dies, the loop zeroes the force and exits.
"""
import multiprocessing
import os
import struct
import time
from multiprocessing import shared_memory

import numpy as np

from hapticsub_ros.core.local_model import SIZE
from hapticsub_ros.devices.backends import make_backend
from hapticsub_ros.devices.base import StylusSample, finite

RING = 1024                    # stylus samples kept for the ROS side (1 s at 1 kHz)
_INTS, _FLOATS = 64, 64        # control slots
_SAMPLE = 9                    # x y z qx qy qz qw b0 b1

# int64 slots
STOP, GO, CONFIG_SEQ, MODEL_SEQ, MODEL_NS, WRENCH_SEQ, WRENCH_NS, ENABLE_SEQ = range(8)
HEAD, FINISHED, CLAMPED, DROPPED, TICKS, STALLS, SERVO_ERRORS, HEARTBEAT = range(16, 24)
OUT_SEQ, PASSIVE_STEPS, MODELS, BAD_SAMPLES = 24, 25, 26, 27
# float64 slots
F_MAX, F_TIMEOUT, F_RAMP, F_ENABLED = range(4)
MODEL_SLOTS = SIZE + 1           # core/local_model.FIELDS, then valid_for [s]
F_MODEL = 8                    # MODEL_SLOTS of them
F_WRENCH = F_MODEL + MODEL_SLOTS   # 3 (slot 25, below F_OUT)
F_OUT = 32                     # 3: the commanded force
F_ENERGY, F_LONGEST_GAP_MS = 35, 36


def shm_layout(buf):
    ints = np.ndarray((_INTS,), np.int64, buffer=buf, offset=0)
    floats = np.ndarray((_FLOATS,), np.float64, buffer=buf, offset=8 * _INTS)
    ring_ns = np.ndarray((RING,), np.int64, buffer=buf, offset=8 * (_INTS + _FLOATS))
    ring = np.ndarray((RING, _SAMPLE), np.float64, buffer=buf,
                      offset=8 * (_INTS + _FLOATS + RING))
    return ints, floats, ring_ns, ring


SHM_SIZE = 8 * (_INTS + _FLOATS + RING + RING * _SAMPLE)
_FLOAT0 = 8 * _INTS                      # byte offsets of the float slots, the ring
_RING_NS0 = 8 * (_INTS + _FLOATS)
_RING0 = 8 * (_INTS + _FLOATS + RING)
_INT = struct.Struct('<q')
_VEC = struct.Struct('<3d')
_MODEL = struct.Struct(f'<{MODEL_SLOTS}d')
_SAMPLE_STRUCT = struct.Struct(f'<{_SAMPLE}d')


class SteadyWall:
    """Wall time [ns] that a step of the wall clock does not move: the wall clock read
    once, then advanced by CLOCK_MONOTONIC (which NTP slews with it but never steps)."""

    def __init__(self):
        self.offset_ns = time.time_ns() - time.monotonic_ns()

    def at(self, monotonic_ns):
        """The wall time [ns] of the monotonic time `monotonic_ns` [ns]."""
        return monotonic_ns + self.offset_ns


class ForceProcess:
    """The ROS side's handle on the force loop process.

    Parameters
    ----------
    spec : (str, dict)
        The backend to build there (`make_backend`).
    rate_hz : float
        The loop's rate for backends without a servo loop of their own.
    mode, passivity, max_damping
        `HandForce` settings.
    max_force, timeout_s, ramp_s : float
        `ForceCommand` settings (changed later with `configure`).
    force_log : str
        File to append (t_ns, x, y, z, fx, fy, fz) of every tick to ('' = none); t_ns is
        the tick's wall time as `SteadyWall` gives it [ns].
    """

    def __init__(self, spec, *, rate_hz=1000.0, mode='local', passivity=True,
                 max_damping=5.0, max_force=10.0, timeout_s=0.05, ramp_s=0.1, force_log='',
                 start_timeout_s=60.0):
        self.shm = shared_memory.SharedMemory(create=True, size=SHM_SIZE)
        self.ints, self.floats, self.ring_ns, self.ring = shm_layout(self.shm.buf)
        self.ints[:] = 0
        self.floats[:] = 0.0
        self.floats[F_ENABLED] = 1.0
        self._seq = {}
        self.configure(max_force=max_force, timeout_s=timeout_s, ramp_s=ramp_s)
        self.read_index = 0
        self.lost_samples = 0
        ctx = multiprocessing.get_context('spawn')
        parent_end, child_end = ctx.Pipe()
        self.proc = ctx.Process(
            target=_child_main, name='hapticsub-force-loop', daemon=True,
            args=(self.shm.name, spec, dict(rate_hz=rate_hz, mode=mode, passivity=passivity,
                                             max_damping=max_damping, force_log=force_log),
                  child_end, os.getpid()))
        self.proc.start()
        child_end.close()
        if not parent_end.poll(start_timeout_s):
            self.close()
            raise RuntimeError('the force loop process did not start')
        status, info = parent_end.recv()
        parent_end.close()
        if status != 'ok':
            self.close()
            raise SystemExit(info)
        self.info = info

    # -- ROS -> loop ------------------------------------------------------------------------
    def _write(self, seq_slot, write):
        ints = self.ints
        ints[seq_slot] += 1        # odd: being written
        write()
        ints[seq_slot] += 1        # even: complete

    def configure(self, *, max_force=None, timeout_s=None, ramp_s=None):
        f = self.floats

        def write():
            if max_force is not None:
                f[F_MAX] = max_force
            if timeout_s is not None:
                f[F_TIMEOUT] = timeout_s
            if ramp_s is not None:
                f[F_RAMP] = ramp_s
        self._write(CONFIG_SEQ, write)

    def set_enabled(self, enabled):
        def write():
            self.floats[F_ENABLED] = 1.0 if enabled else 0.0
        self._write(ENABLE_SEQ, write)

    def _stamped(self, seq_slot, layout, slot, values, ns_slot, now_ns):
        """Write `values` at float slot `slot` and `now_ns` at int slot `ns_slot`, under
        the seqlock `seq_slot` (struct, not numpy: this runs for every message)."""
        ints, buf = self.ints, self.shm.buf
        ints[seq_slot] += 1
        layout.pack_into(buf, _FLOAT0 + 8 * slot, *values)
        _INT.pack_into(buf, 8 * ns_slot, now_ns)
        ints[seq_slot] += 1

    def set_model(self, values, *, valid_for_s=0.0):
        """A force model (core/local_model.FIELDS) that arrived now, to be rendered at most
        `valid_for_s` [s] (0: the timeout's). Stamped here with the monotonic clock the
        loop judges its age by (the module's doc), never with a clock a caller chose."""
        self._stamped(MODEL_SEQ, _MODEL, F_MODEL, (*values, valid_for_s), MODEL_NS,
                      time.monotonic_ns())

    def set_wrench(self, force):
        """A wrench (fx, fy, fz) that arrived now (stamped as `set_model`)."""
        self._stamped(WRENCH_SEQ, _VEC, F_WRENCH, force, WRENCH_NS, time.monotonic_ns())

    def go(self):
        """Start reading the backend (a finite script starts now)."""
        self.ints[GO] = 1

    # -- loop -> ROS ------------------------------------------------------------------------
    def samples(self):
        """The stylus samples taken since the last call (oldest first)."""
        head = int(self.ints[HEAD])
        start = self.read_index
        if head - start > RING:
            self.lost_samples += head - start - RING
            start = head - RING
        out = []
        buf = self.shm.buf
        for k in range(start, head):
            i = k % RING
            v = _SAMPLE_STRUCT.unpack_from(buf, _RING0 + 8 * _SAMPLE * i)
            stamp = _INT.unpack_from(buf, _RING_NS0 + 8 * i)[0]
            # Plain tuples: the ROS side only reads them (1 kHz, no numpy per sample).
            out.append(StylusSample(stamp, v[0:3], v[3:7], (int(v[7]), int(v[8]))))
        self.read_index = head
        return out

    @property
    def output(self):
        """The force last commanded to the device [N] (3,)."""
        for _ in range(3):
            s1 = int(self.ints[OUT_SEQ])
            out = self.floats[F_OUT:F_OUT + 3].copy()
            if s1 == int(self.ints[OUT_SEQ]) and not s1 & 1:
                return out
        return out

    def counter(self, slot):
        return int(self.ints[slot])

    @property
    def energy(self):
        return float(self.floats[F_ENERGY])

    @property
    def longest_gap_ms(self):
        return float(self.floats[F_LONGEST_GAP_MS])

    def finished(self):
        return bool(self.ints[FINISHED])

    def alive(self):
        return self.proc.is_alive()

    def close(self, timeout_s=5.0):
        """Zero the force and stop the loop (it closes the device), then free the memory."""
        self.ints[STOP] = 1
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout_s)
        try:
            self.shm.close()
            self.shm.unlink()
        except FileNotFoundError:
            pass


class ForceLoop:
    """The loop process's state (runs in the child)."""

    def __init__(self, shm_name, spec, settings, parent_pid):
        from hapticsub_ros.devices.base import ForceCommand
        from hapticsub_ros.devices.hand import HandForce
        self.shm = shared_memory.SharedMemory(name=shm_name)
        self.ints, self.floats, self.ring_ns, self.ring = shm_layout(self.shm.buf)
        self.parent_pid = parent_pid
        f = self.floats
        self.command = ForceCommand(max_force=f[F_MAX], timeout_s=f[F_TIMEOUT], ramp_s=f[F_RAMP])
        self.hand = HandForce(self.command, mode=settings['mode'],
                              passivity=settings['passivity'],
                              max_damping=settings['max_damping'])
        self.rate_hz = float(settings['rate_hz'])
        self.seen = {}
        self.log = open(settings['force_log'], 'ab', buffering=0) \
            if settings['force_log'] else None
        self.log_buf = bytearray()
        self.backend = make_backend(spec)
        self.position = None
        self.last_tick_ns = None
        self.wall = SteadyWall()

    def _read(self, seq_slot, read):
        """read() under the seqlock, when the record changed since last time."""
        s1 = int(self.ints[seq_slot])
        if s1 & 1 or self.seen.get(seq_slot) == s1:
            return False
        read()
        if int(self.ints[seq_slot]) != s1:
            return False           # written meanwhile: taken at the next tick
        self.seen[seq_slot] = s1
        return True

    def take_inputs(self, now_ns):
        """What the ROS side wrote since the last tick."""
        from hapticsub_ros.core.errors import InputError
        from hapticsub_ros.core.local_model import LocalForceModel
        f, ints = self.floats, self.ints
        got = {}
        if self._read(CONFIG_SEQ, lambda: got.update(
                cfg=(float(f[F_MAX]), float(f[F_TIMEOUT]), float(f[F_RAMP])))):
            mx, timeout, ramp = got['cfg']
            self.command.configure(max_force=mx, timeout_s=timeout, ramp_s=ramp)
        if self._read(ENABLE_SEQ, lambda: got.update(enabled=bool(f[F_ENABLED]))):
            self.command.set_enabled(got['enabled'], now_ns)
        if self._read(MODEL_SEQ, lambda: got.update(
                model=(f[F_MODEL:F_MODEL + MODEL_SLOTS].tolist(), int(ints[MODEL_NS])))):
            values, at_ns = got['model']
            try:
                self.hand.set_model(LocalForceModel.from_list(values[:SIZE],
                                                              valid_for_s=values[SIZE]), at_ns)
            except InputError:
                self.hand.bad_models += 1
                self.command.dropped += 1
        if self._read(WRENCH_SEQ, lambda: got.update(
                wrench=(f[F_WRENCH:F_WRENCH + 3].tolist(), int(ints[WRENCH_NS])))):
            self.hand.set_wrench(*got['wrench'])

    def force(self, now_ns, position):
        """One tick of the hand's loop (also the servo source of a device)."""
        self.take_inputs(now_ns)
        out = self.hand.update(now_ns, position)
        self.publish(now_ns, position, out)
        return out

    def publish(self, now_ns, position, out):
        ints, f = self.ints, self.floats
        ints[OUT_SEQ] += 1
        f[F_OUT:F_OUT + 3] = out
        ints[OUT_SEQ] += 1
        f[F_ENERGY] = self.hand.energy
        ints[CLAMPED] = self.command.clamped
        ints[DROPPED] = self.command.dropped
        ints[PASSIVE_STEPS] = self.hand.passivity.active_steps if self.hand.passivity else 0
        ints[MODELS] = self.hand.models
        ints[BAD_SAMPLES] = self.hand.bad_samples
        ints[TICKS] += 1
        ints[HEARTBEAT] = now_ns
        if self.last_tick_ns is not None:
            gap_ms = (now_ns - self.last_tick_ns) * 1e-6
            if gap_ms > 100.0:
                ints[STALLS] += 1
            if gap_ms > f[F_LONGEST_GAP_MS]:
                f[F_LONGEST_GAP_MS] = gap_ms
        self.last_tick_ns = now_ns
        if self.log is not None:
            self.log_buf += np.array([self.wall.at(now_ns)], np.int64).tobytes() + np.array(
                [position[0], position[1], position[2], out[0], out[1], out[2]]).tobytes()
            if len(self.log_buf) >= 560:       # every 10 ticks
                self.log.write(bytes(self.log_buf))
                self.log_buf.clear()

    def push_sample(self, sample):
        ints = self.ints
        i = int(ints[HEAD]) % RING
        self.ring_ns[i] = sample.stamp_ns
        p, q = sample.position, sample.orientation
        b = tuple(sample.buttons) + (0, 0)
        self.ring[i] = (p[0], p[1], p[2], q[0], q[1], q[2], q[3], b[0], b[1])
        ints[HEAD] += 1

    def parent_gone(self):
        return os.getppid() != self.parent_pid

    def run(self):
        """Tick at rate_hz (or let the device's servo loop tick) until stopped. Every tick
        is timed by the monotonic clock (the module's doc)."""
        backend = self.backend
        servo = hasattr(backend, 'set_force_source')
        if servo:
            backend.set_force_source(self.force)
        period_ns = int(1e9 / self.rate_hz)
        next_ns = time.monotonic_ns()
        zero = np.zeros(3)
        last_sample_ns = None
        while not self.ints[STOP] and not self.parent_gone():
            if servo:
                sample = backend.read(time.monotonic_ns()) if self.ints[GO] else None
                # The servo source has judged (and counted) the sample: a non-finite one
                # is never published as a pose.
                if sample is not None and sample.stamp_ns != last_sample_ns and \
                        finite(sample.position):
                    last_sample_ns = sample.stamp_ns
                    self.push_sample(StylusSample(self.wall.at(time.monotonic_ns()),
                                                  sample.position, sample.orientation,
                                                  sample.buttons))
                self.ints[SERVO_ERRORS] = getattr(backend, 'servo_errors', 0)
                time.sleep(0.0005)
                continue
            now_ns = time.monotonic_ns()
            sample = backend.read(now_ns) if self.ints[GO] else None
            if sample is None and self.ints[GO] and backend.finished():
                self.ints[FINISHED] = 1
            if sample is not None and self.hand.accept(sample.position):
                self.position = sample.position
                self.push_sample(StylusSample(self.wall.at(now_ns), sample.position,
                                              sample.orientation, sample.buttons))
            if self.position is not None:
                backend.command_force(self.force(now_ns, self.position))
            else:
                self.take_inputs(now_ns)
                self.ints[BAD_SAMPLES] = self.hand.bad_samples
                backend.command_force(zero)
            next_ns += period_ns
            delay = next_ns - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay * 1e-9)
            else:
                next_ns = time.monotonic_ns()   # late: do not try to catch up
        self.close()

    def close(self):
        try:
            if hasattr(self.backend, 'set_force_source'):
                self.backend.set_force_source(None)
            self.backend.command_force(np.zeros(3))
            self.backend.close()
        finally:
            if self.log is not None:
                self.log.write(bytes(self.log_buf))
                self.log.close()
            self.shm.close()


def _child_main(shm_name, spec, settings, pipe, parent_pid):
    import signal
    from hapticsub_ros.core.errors import HapticsubError
    # Ctrl-C goes to the whole foreground group: the ROS process ends the loop (stop flag)
    # after it has zeroed the force, so the loop itself ignores SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        loop = ForceLoop(shm_name, spec, settings, parent_pid)
    except SystemExit as exc:
        pipe.send(('error', str(exc.code)))
        return
    except (HapticsubError, ValueError) as exc:   # a bad parameter, no device: its message
        pipe.send(('error', str(exc)))
        return
    except Exception as exc:  # noqa: BLE001 - reported to the ROS process, which exits
        pipe.send(('error', f'{type(exc).__name__}: {exc}'))
        return
    backend = loop.backend
    info = {k: getattr(backend, k) for k in ('peak_force_n', 'continuous_force_n',
                                             'encoder_calibration') if hasattr(backend, k)}
    pipe.send(('ok', info))
    pipe.close()
    loop.run()
