"""PHANTOM / Touch devices through the vendor's OpenHaptics runtime (libHD, loaded through
ctypes only for this backend).

Frames: OpenHaptics reports the tip in millimetres in the device frame (x right, y up,
z toward the user). stylus_base has z up (the tissue's outward normal) and y away from the
user, so p_base = R (p_dev * 1e-3) + offset with R mapping x -> x, y -> z, z -> -y; forces go
back as f_dev = R^T f_base [N].
"""
import threading
import time

import numpy as np

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.devices.base import StylusSample

DEVICE_TO_BASE = np.array([[1.0, 0.0, 0.0],
                           [0.0, 0.0, -1.0],
                           [0.0, 1.0, 0.0]])
"""(3, 3) rotation from the OpenHaptics device frame to stylus_base."""


class OpenHapticsMissing(HapticsubError, RuntimeError):
    """The OpenHaptics runtime (libHD) is not installed, or the device did not initialise."""


def device_to_base(position_mm, offset_m=(0.0, 0.0, 0.0), scale=1.0):
    """Tip position: device frame [mm] -> stylus_base [m], the device's motion scaled by
    `scale` (workspace scaling: position only, forces are rendered as computed)."""
    return DEVICE_TO_BASE @ (np.asarray(position_mm, dtype=np.float64) * (1e-3 * scale)) + \
        np.asarray(offset_m, dtype=np.float64)


def base_to_device_force(force_n):
    """Force: stylus_base [N] -> device frame [N]."""
    return DEVICE_TO_BASE.T @ np.asarray(force_n, dtype=np.float64)


def rotation_to_quaternion(rot):
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix."""
    m = np.asarray(rot, dtype=np.float64)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = np.copysign(np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1])
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def sample_from_transform(transform, buttons, stamp_ns, offset_m=(0.0, 0.0, 0.0), scale=1.0):
    """A StylusSample from OpenHaptics' column-major 4x4 transform (mm) and button bits."""
    t = np.asarray(transform, dtype=np.float64).reshape(4, 4)
    position = device_to_base(t[3, :3], offset_m, scale)
    orientation = rotation_to_quaternion(DEVICE_TO_BASE @ t[:3, :3].T)
    bits = int(buttons)
    return StylusSample(stamp_ns, position, orientation, (bits & 1, (bits >> 1) & 1))


# The HD API's codes (OpenHaptics reference), mapped here: pyOpenHaptics 1.0.1's table lacked
# warm motors, exceeded force and the device faults, and raised KeyError in the servo loop.
HD_ERRORS = {
    0x0100: 'invalid enum', 0x0101: 'invalid value', 0x0103: 'invalid operation',
    0x0104: 'bad handle', 0x0200: 'warm motors', 0x0201: 'exceeded max force',
    0x0202: 'exceeded max force impulse', 0x0203: 'exceeded max velocity',
    0x0204: 'force error', 0x0300: 'device fault', 0x0301: 'device already initiated',
    0x0302: 'communication error', 0x0303: 'communication configuration error',
    0x0304: 'timer error', 0x0400: 'illegal begin', 0x0401: 'illegal end',
}
HD_CALIBRATION = {0x5000: 'ok', 0x5001: 'needs update (move the stylus through the workspace)',
                  0x5002: 'needs manual input (put the stylus in its inkwell or run the '
                          "vendor's calibration)"}
HD_INVALID_HANDLE = 0xFFFFFFFF
HD_CALLBACK_CONTINUE = 1
HD_CURRENT_BUTTONS, HD_CURRENT_TRANSFORM, HD_CURRENT_FORCE = 0x2000, 0x2052, 0x2700
HD_NOMINAL_MAX_FORCE, HD_NOMINAL_MAX_CONTINUOUS_FORCE = 0x2603, 0x2604
HD_FORCE_OUTPUT, HD_MAX_FORCE_CLAMPING = 0x4000, 0x4001
HD_MAX_SCHEDULER_PRIORITY = (1 << 16) - 1


def hd_error_text(code):
    """'device fault (0x300)' for an HD error code, known or not."""
    return f'{HD_ERRORS.get(code, "unknown HD error")} (0x{code:x})'


class HDRuntime:
    """The few libHD calls the backend needs, through ctypes (libHD is the vendor's C
    runtime; this wraps its documented API, as pyOpenHaptics does, without the parts of
    that wrapper that crashed on the real library: a callback nothing kept alive, an error
    table missing codes, frames left open by an exception)."""

    def __init__(self, library='libHD.so'):
        import ctypes
        try:
            self.lib = ctypes.CDLL(library)
        except OSError as exc:
            raise OpenHapticsMissing(
                f'the openhaptics backend needs the OpenHaptics runtime ({library} from the '
                f'device vendor, on LD_LIBRARY_PATH): {exc}') from None

        class ErrorInfo(ctypes.Structure):
            _fields_ = [('errorCode', ctypes.c_uint), ('internalErrorCode', ctypes.c_int),
                        ('hHD', ctypes.c_uint)]
        lib, c = self.lib, ctypes
        lib.hdInitDevice.argtypes, lib.hdInitDevice.restype = [c.c_char_p], c.c_uint
        lib.hdGetError.restype = ErrorInfo
        for name in ('hdBeginFrame', 'hdEndFrame', 'hdDisableDevice', 'hdMakeCurrentDevice'):
            getattr(lib, name).argtypes = [c.c_uint]
        for name in ('hdEnable', 'hdDisable'):
            getattr(lib, name).argtypes = [c.c_uint]
        lib.hdGetDoublev.argtypes = [c.c_uint, c.POINTER(c.c_double)]
        lib.hdSetDoublev.argtypes = [c.c_uint, c.POINTER(c.c_double)]
        lib.hdGetIntegerv.argtypes = [c.c_uint, c.POINTER(c.c_int)]
        lib.hdGetString.argtypes, lib.hdGetString.restype = [c.c_uint], c.c_char_p
        lib.hdCheckCalibration.restype = c.c_uint
        self.callback_type = c.CFUNCTYPE(c.c_uint, c.c_void_p)
        lib.hdScheduleAsynchronous.argtypes = [self.callback_type, c.c_void_p, c.c_ushort]
        lib.hdScheduleAsynchronous.restype = c.c_ulong
        self.ctypes = c

    def error(self):
        """The pending HD error code (0: none)."""
        return int(self.lib.hdGetError().errorCode)

    def doubles(self, what, n):
        out = (self.ctypes.c_double * n)()
        self.lib.hdGetDoublev(what, out)
        return list(out)

    def set_force(self, force):
        self.lib.hdSetDoublev(HD_CURRENT_FORCE, (self.ctypes.c_double * 3)(*force))

    def buttons(self):
        out = self.ctypes.c_int(0)
        self.lib.hdGetIntegerv(HD_CURRENT_BUTTONS, out)
        return out.value


class OpenHapticsStylus:
    """A StylusBackend on a real device: libHD's 1 kHz servo loop reads the tip and renders
    the commanded force, clamped to the device's nominal peak force and, averaged over a
    second, to its continuous one.

    `hd` and `device_factory` replace the device by a fake in tests (`hd` then provides
    get_transform, get_buttons, set_force; the factory gets the servo function).
    """

    def __init__(self, *, device_name='Default Device', offset_m=(0.0, 0.0, 0.0), scale=1.0,
                 hd=None, device_factory=None, library='libHD.so'):
        self.offset_m = np.asarray(offset_m, dtype=np.float64)
        self.scale = float(scale)
        self.encoder_calibration = 'ok'
        self._lock = threading.Lock()
        self._sample = None
        self._force = np.zeros(3)
        self._zero_frames = 0
        self._source = None             # HandForce.update, run in the servo loop
        self.servo_errors = 0          # exceptions caught inside the servo callback
        self.device_errors = {}        # HD error text: count
        self.peak_force_n = self.continuous_force_n = float('inf')
        self._mean_force = 0.0          # |F| averaged over ~1 s (continuous limit)
        self.runtime = self._device = self._callback = None
        self.hd = hd
        if hd is not None:
            self._device = device_factory(self._servo) if device_factory else None
            return
        hd = self.runtime = HDRuntime(library)
        self.handle = hd.lib.hdInitDevice(device_name.encode())
        code = hd.error()
        if self.handle == HD_INVALID_HANDLE or code:
            raise OpenHapticsMissing(f'OpenHaptics device {device_name!r} did not initialise: '
                                     f'{hd_error_text(code or 0x0104)}')
        status = int(hd.lib.hdCheckCalibration())
        self.encoder_calibration = HD_CALIBRATION.get(
            status, f'unknown calibration status 0x{status:x}')
        self.peak_force_n = hd.doubles(HD_NOMINAL_MAX_FORCE, 1)[0]
        self.continuous_force_n = hd.doubles(HD_NOMINAL_MAX_CONTINUOUS_FORCE, 1)[0]
        hd.lib.hdEnable(HD_FORCE_OUTPUT)
        hd.lib.hdEnable(HD_MAX_FORCE_CLAMPING)     # the device's own clamp as well
        # ctypes calls into a callback object only while Python holds it: kept here for the
        # device's life (a temporary one segfaulted the servo thread).
        self._callback = hd.callback_type(self._hd_servo)
        hd.lib.hdStartScheduler()
        hd.lib.hdScheduleAsynchronous(self._callback, None, HD_MAX_SCHEDULER_PRIORITY)

    def _hd_servo(self, _data):
        """libHD's servo callback: one frame, always closed, never an exception out."""
        hd = self.runtime
        hd.lib.hdBeginFrame(self.handle)
        try:
            t = hd.doubles(HD_CURRENT_TRANSFORM, 16)
            self._step(t, hd.buttons(), hd.set_force)
        except Exception:  # noqa: BLE001 - nothing may leave the servo thread
            self.servo_errors += 1
            try:
                hd.set_force((0.0, 0.0, 0.0))
            except Exception:  # noqa: BLE001
                pass
        finally:
            hd.lib.hdEndFrame(self.handle)
        code = hd.error()
        if code:
            text = hd_error_text(code)
            self.device_errors[text] = self.device_errors.get(text, 0) + 1
        return HD_CALLBACK_CONTINUE

    def _servo(self):
        """One servo step on the fake device of the tests."""
        self._step(self.hd.get_transform(), self.hd.get_buttons(), self.hd.set_force)

    def _step(self, transform, buttons, set_force):
        now_ns = time.monotonic_ns()
        sample = sample_from_transform(transform, buttons, now_ns, self.offset_m, self.scale)
        with self._lock:
            self._sample = sample
            force = self._force
            source = self._source
        if source is not None:
            # The force loop's clock (monotonic: devices/force_process.py); the source
            # checks the position (HandForce.accept) before anything uses it.
            force = source(now_ns, sample.position)
        norm = float(np.linalg.norm(force))
        limit = self.peak_force_n
        if self._mean_force > self.continuous_force_n:   # too much for too long: back off
            limit = min(limit, self.continuous_force_n)
        if norm > limit:
            force, norm = force * (limit / norm), limit
        self._mean_force += (norm - self._mean_force) * 1e-3   # 1 s time constant at 1 kHz
        set_force(base_to_device_force(force).tolist())
        if norm == 0.0:
            self._zero_frames += 1

    def set_force_source(self, source):
        """Run `source(now_ns, position) -> force [N, stylus_base]` in every servo frame
        (the device's position [m] in stylus_base, read in that frame) instead of
        rendering the last `command_force` (None: back to that). The device then applies
        the clamp, the stale ramp and enable_force at its own rate, whatever the node's
        timer does; the servo loop never waits on DDS (`source` only reads state the node
        sets)."""
        with self._lock:
            self._source = source

    def read(self, now_ns):
        """Latest servo-loop sample (None before the first one)."""
        with self._lock:
            return self._sample

    def command_force(self, force):
        """Force for the servo loop to render [N, stylus_base]."""
        with self._lock:
            self._force = np.asarray(force, dtype=np.float64).copy()
            if self._force.any():
                self._zero_frames = 0

    def finished(self):
        """A device never runs out."""
        return False

    def close(self):
        """Zero the force, let the servo loop render it for a frame or more, then stop the
        scheduler and release the device."""
        self.set_force_source(None)
        self.command_force(np.zeros(3))
        if self.runtime is not None:
            deadline = time.monotonic() + 0.1
            while self._zero_frames < 2 and time.monotonic() < deadline:
                time.sleep(0.001)
            self.runtime.lib.hdStopScheduler()
            self.runtime.lib.hdDisableDevice(self.handle)
        elif self._device is not None:
            self._device.close()
