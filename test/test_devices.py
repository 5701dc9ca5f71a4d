"""Stylus backends and the force command, without ROS."""
import numpy as np
import pytest

from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.devices.openhaptics import OpenHapticsMissing, OpenHapticsStylus, \
    base_to_device_force, device_to_base, sample_from_transform
from hapticsub_ros.devices.scripted import ScriptedStylus
from ros_helpers import PACKAGE_DIR

MS = 1_000_000


def test_press_goes_down_holds_and_comes_back_deterministically():
    a = ScriptedStylus('press', depth=0.01, ramp_s=1.0, hold_s=0.5, idle_s=0.2)
    b = ScriptedStylus('press', depth=0.01, ramp_s=1.0, hold_s=0.5, idle_s=0.2)
    za = [a.read(k * MS).position[2] for k in range(0, 2700)]
    zb = [b.read(k * MS).position[2] for k in range(0, 2700)]
    assert za == zb
    assert za[0] == pytest.approx(0.005) and min(za) == pytest.approx(-0.01)
    assert za[1200] == pytest.approx(-0.01)  # holding
    assert a.read(2800 * MS) is None and a.finished()


def test_sweep_on_a_sphere_keeps_the_depth():
    r = 0.15
    s = ScriptedStylus('sweep', depth=0.004, ramp_s=0.5, hold_s=1.0, surface_radius=r,
                       sweep_length=0.06)
    centre = np.array([0.0, 0.0, -r])
    s.read(0)  # the script's clock starts at the first read
    depths = [r - np.linalg.norm(s.read(k * MS).position - centre) for k in range(600, 1450)]
    np.testing.assert_allclose(depths, 0.004, atol=1e-12)
    xs = [s.read(k * MS).position[0] for k in (600, 1450)]
    assert xs[0] < -0.02 and xs[1] > 0.02


def test_random_walk_is_seeded_and_bounded():
    walk = [ScriptedStylus('random_walk', seed=3, walk_radius=0.005, duration_s=3.0)
            for _ in range(2)]
    other = ScriptedStylus('random_walk', seed=4, walk_radius=0.005, duration_s=3.0)
    pa = np.array([walk[0].read(k * MS).position for k in range(0, 2900, 7)])
    pb = np.array([walk[1].read(k * MS).position for k in range(0, 2900, 7)])
    pc = np.array([other.read(k * MS).position for k in range(0, 2900, 7)])
    np.testing.assert_array_equal(pa, pb)
    assert np.abs(pa - pc).max() > 1e-4
    assert np.linalg.norm(pa[:, :2], axis=1).max() <= 0.005 + 1e-12


def test_poke_is_periodic():
    p = ScriptedStylus('poke', depth=0.01, frequency_hz=2.0, cycles=2)
    z = np.array([p.read(k * MS).position[2] for k in range(0, 1000)])
    assert z[250] == pytest.approx(-0.01) and z[750] == pytest.approx(-0.01)
    assert z[500] == pytest.approx(0.005)


def test_unknown_trajectory_is_rejected_by_name():
    with pytest.raises(ValueError, match="'zigzag'"):
        ScriptedStylus('zigzag')


def test_force_is_clamped_and_non_finite_wrenches_are_dropped():
    cmd = ForceCommand(max_force=2.0, max_rate=1e9)
    cmd.update(0)
    cmd.set_wrench([0.0, 0.0, 5.0], 0)
    assert np.linalg.norm(cmd.update(MS)) == pytest.approx(2.0)
    cmd.set_wrench([np.nan, 0.0, 0.0], 2 * MS)
    assert cmd.dropped == 1 and cmd.clamped == 1
    assert np.linalg.norm(cmd.update(2 * MS)) == pytest.approx(2.0)


def test_stale_wrench_ramps_the_force_to_zero():
    cmd = ForceCommand(max_force=10.0, timeout_s=0.05, ramp_s=0.1, max_rate=1e9)
    cmd.update(0)
    cmd.set_wrench([0.0, 0.0, 3.0], 0)
    forces = {}
    for k in range(1, 300):
        forces[k] = np.linalg.norm(cmd.update(k * MS))
    assert forces[50] == pytest.approx(3.0)  # still fresh
    assert 0.0 < forces[100] < 3.0           # ramping
    assert forces[151] == 0.0 and forces[299] == 0.0
    assert all(forces[k + 1] <= forces[k] + 1e-12 for k in range(51, 298))


def test_force_rate_is_limited():
    cmd = ForceCommand(max_force=10.0, max_rate=1000.0)
    cmd.update(0)
    cmd.set_wrench([0.0, 0.0, 5.0], 0)
    assert np.linalg.norm(cmd.update(MS)) == pytest.approx(1.0)  # 1000 N/s for 1 ms


class FakeHD:
    """pyOpenHaptics' hd module: a transform in mm (column-major), buttons, force out."""

    def __init__(self, position_mm, rotation=np.eye(3), buttons=0):
        t = np.eye(4)
        t[:3, :3] = np.asarray(rotation).T
        t[3, :3] = position_mm
        self.transform = t.tolist()
        self.buttons = buttons
        self.forces = []

    def get_transform(self):
        return self.transform

    def get_buttons(self):
        return self.buttons

    def set_force(self, f):
        self.forces.append(f)


def test_device_millimetres_and_frame_become_stylus_base_metres():
    # Device y is up: 20 mm up on the device is +0.02 m along stylus_base z (the normal).
    np.testing.assert_allclose(device_to_base([0.0, 20.0, 0.0]), [0.0, 0.0, 0.02])
    # Device z points at the user: toward the user is -y in stylus_base.
    np.testing.assert_allclose(device_to_base([0.0, 0.0, 10.0]), [0.0, -0.01, 0.0])
    np.testing.assert_allclose(device_to_base([5.0, 0.0, 0.0], offset_m=(0, 0, -0.1)),
                               [0.005, 0.0, -0.1])
    # A push up (+z in stylus_base) is +y on the device.
    np.testing.assert_allclose(base_to_device_force([0.0, 0.0, 1.5]), [0.0, 1.5, 0.0])


def test_fake_device_servo_loop_reads_pose_and_renders_force():
    hd = FakeHD([10.0, -30.0, 5.0], buttons=0b10)
    callbacks = []
    stylus = OpenHapticsStylus(hd=hd, device_factory=lambda cb: callbacks.append(cb))
    stylus.command_force(np.array([0.0, 0.0, 2.0]))
    callbacks[0]()
    sample = stylus.read(0)
    np.testing.assert_allclose(sample.position, [0.01, -0.005, -0.03])
    np.testing.assert_allclose(sample.orientation, [np.sin(np.pi / 4), 0, 0, np.cos(np.pi / 4)])
    assert sample.buttons == (0, 1)
    np.testing.assert_allclose(hd.forces[-1], [0.0, 2.0, 0.0])
    stylus.close()


def test_orientation_of_an_identity_device_pose_is_the_frame_change():
    s = sample_from_transform(np.eye(4), 1, 0)
    # R_base = D: a rotation of +90 deg about x.
    np.testing.assert_allclose(s.orientation, [np.sin(np.pi / 4), 0, 0, np.cos(np.pi / 4)])
    assert s.buttons == (1, 0)


def test_missing_runtime_says_what_is_missing():
    with pytest.raises(OpenHapticsMissing, match='OpenHaptics runtime .libHD-not-here.so'):
        OpenHapticsStylus(library='libHD-not-here.so')


def test_bag_backend_replays_recorded_poses_at_the_recorded_pace():
    import os
    from hapticsub_ros.recording.bags import read_poses
    from hapticsub_ros.devices.bag import BagStylus
    bag = os.path.join(PACKAGE_DIR, 'bags', 'press_flat_patch')
    log, _stamps, positions = read_poses(bag)
    stylus = BagStylus(bag, rate=2.0)
    seen = []
    t = 0
    while not stylus.finished():
        sample = stylus.read(t)
        if sample is not None:
            seen.append((t, sample.position))
        t += MS // 4
    # Every recorded pose comes out once, in order, at half the recorded time (rate 2).
    assert len(seen) == len(positions)
    np.testing.assert_array_equal(np.array([p for _, p in seen]), positions)
    recorded = (log - log[0]) / 2.0
    played = np.array([t for t, _ in seen], dtype=float)
    assert np.abs(played - recorded).max() <= MS // 4


@pytest.mark.parametrize('pace', ['sequence', 'clock'])
def test_bag_backend_after_a_late_read(pace):
    """A 5 ms stall: the sequence pace still plays every pose in order (and lags), the
    clock pace jumps to the pose due and skips the ones in between."""
    import os
    from hapticsub_ros.recording.bags import read_poses
    from hapticsub_ros.devices.bag import BagStylus
    bag = os.path.join(PACKAGE_DIR, 'bags', 'press_flat_patch')
    _log, _stamps, positions = read_poses(bag)
    stylus = BagStylus(bag, pace=pace)
    seen, index, t, reads = [], [], 0, 0
    while not stylus.finished():
        sample = stylus.read(t)
        if sample is not None:
            seen.append(sample.position)
            index.append(stylus.index)
        reads += 1
        t += 5 * MS if reads == 100 else MS
        assert reads < 3 * len(positions)
    seen = np.array(seen)
    if pace == 'sequence':
        np.testing.assert_array_equal(seen, positions)
    else:
        assert len(positions) - 6 <= len(seen) < len(positions)
        np.testing.assert_array_equal(seen, positions[index])
        assert np.all(np.diff(index) > 0) and np.diff(index).max() >= 4


def test_bag_backend_rejects_an_unknown_pace():
    import os
    from hapticsub_ros.devices.bag import BagStylus
    bag = os.path.join(PACKAGE_DIR, 'bags', 'press_flat_patch')
    with pytest.raises(ValueError, match="pace must be one of sequence, clock, got 'fast'"):
        BagStylus(bag, pace='fast')


def test_bag_backend_names_a_missing_bag():
    from hapticsub_ros.recording.bags import BagError
    from hapticsub_ros.devices.bag import BagStylus
    with pytest.raises(BagError, match='no such bag folder'):
        BagStylus('/nonexistent/bag')


def test_a_lowered_clamp_holds_at_the_next_update_not_only_for_the_next_wrench():
    """A clamp lowered at run time (max_force_n := 0.5 while 1.28 N is commanded) holds for
    the force being commanded, at once; a new timeout and ramp change when and how fast a
    stale force goes to zero."""
    cmd = ForceCommand(max_force=8.0, timeout_s=0.05, ramp_s=0.1)
    ms = 1_000_000
    for k in range(200):
        cmd.set_wrench((0.0, 0.0, 1.28), k * ms)
        out = cmd.update(k * ms)
    assert np.linalg.norm(out) == pytest.approx(1.28)
    cmd.configure(max_force=0.5)
    assert np.linalg.norm(cmd.update(200 * ms)) <= 0.5 + 1e-12
    cmd.set_wrench((0.0, 0.0, 1.28), 201 * ms)
    assert np.linalg.norm(cmd.update(201 * ms)) <= 0.5 + 1e-12
    cmd.configure(timeout_s=0.5, ramp_s=0.2)   # the last wrench at 201 ms
    assert np.linalg.norm(cmd.update(650 * ms)) == pytest.approx(0.5)   # not stale yet
    cmd.update(702 * ms)                                                # stale from here
    assert np.linalg.norm(cmd.update(760 * ms)) < 0.5                   # ramping
    assert np.linalg.norm(cmd.update(905 * ms)) == 0.0                  # 0.2 s ramp done


def test_health_levels_come_from_the_thresholds():
    from hapticsub_ros.nodes.stats import ERROR, OK, WARN, health
    assert health(pose_rate_hz=995.0, expected_hz=1000.0) == (OK, 'ok')
    assert health(pose_rate_hz=850.0, expected_hz=1000.0)[0] == WARN
    assert health(pose_rate_hz=400.0, expected_hz=1000.0)[0] == ERROR
    assert health(pose_rate_hz=float('nan'), expected_hz=1000.0)[0] == OK
    assert health(missed=11, steps=1000)[0] == WARN and health(missed=10, steps=1000)[0] == OK
    assert health(wrench_stale=True) == (WARN, 'wrench stale: force ramped to zero')
    assert health(stall_ms=150.0)[0] == ERROR and health(stall_ms=90.0)[0] == OK
