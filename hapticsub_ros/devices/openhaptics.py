"""PHANTOM / Touch devices through pyOpenHaptics (optional; imported only for this backend).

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
    """pyOpenHaptics or the OpenHaptics runtime (libHD) is not installed."""


def device_to_base(position_mm, offset_m=(0.0, 0.0, 0.0)):
    """Tip position: device frame [mm] -> stylus_base [m]."""
    return DEVICE_TO_BASE @ (np.asarray(position_mm, dtype=np.float64) * 1e-3) + \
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


def sample_from_transform(transform, buttons, stamp_ns, offset_m=(0.0, 0.0, 0.0)):
    """A StylusSample from OpenHaptics' column-major 4x4 transform (mm) and button bits."""
    t = np.asarray(transform, dtype=np.float64).reshape(4, 4)
    position = device_to_base(t[3, :3], offset_m)
    orientation = rotation_to_quaternion(DEVICE_TO_BASE @ t[:3, :3].T)
    bits = int(buttons)
    return StylusSample(stamp_ns, position, orientation, (bits & 1, (bits >> 1) & 1))


class OpenHapticsStylus:
    """A StylusBackend on a real device; `hd` is the pyOpenHaptics module (or a fake)."""

    def __init__(self, *, device_name='Default Device', offset_m=(0.0, 0.0, 0.0), hd=None,
                 device_factory=None):
        if hd is None:
            try:
                import pyOpenHaptics.hd as hd  # noqa: PLC0415
                from pyOpenHaptics.hd_callback import hd_callback
                from pyOpenHaptics.hd_device import HapticDevice
            except (ImportError, OSError) as exc:
                raise OpenHapticsMissing(
                    'the openhaptics backend needs pyOpenHaptics and the OpenHaptics runtime '
                    f'(libHD.so from the device vendor): {exc}') from None
            device_factory = lambda cb: HapticDevice(device_name=device_name,  # noqa: E731
                                                     callback=hd_callback(cb),
                                                     scheduler_type='async')
        self.hd = hd
        self.offset_m = np.asarray(offset_m, dtype=np.float64)
        self._lock = threading.Lock()
        self._sample = None
        self._force = np.zeros(3)
        self._device = device_factory(self._servo) if device_factory else None

    def _servo(self):
        """Runs in the device's servo loop: read the state, render the last force."""
        sample = sample_from_transform(self.hd.get_transform(), self.hd.get_buttons(),
                                       time.monotonic_ns(), self.offset_m)
        with self._lock:
            self._sample = sample
            force = self._force
        self.hd.set_force(base_to_device_force(force).tolist())

    def read(self, now_ns):
        """Latest servo-loop sample (None before the first one)."""
        with self._lock:
            return self._sample

    def command_force(self, force):
        """Force for the servo loop to render [N, stylus_base]."""
        with self._lock:
            self._force = np.asarray(force, dtype=np.float64).copy()

    def finished(self):
        """A device never runs out."""
        return False

    def close(self):
        """Zero the force, then release the device."""
        self.command_force(np.zeros(3))
        if self._device is not None:
            self._device.close()
