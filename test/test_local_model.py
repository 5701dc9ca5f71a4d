"""The local force model: the model, its curve, the passivity controller, the
hand's loop under delay and loss (offline chain, exact ticks), and the force loop's process."""
import math
import time

import numpy as np
import pytest

from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.sim.force_curve import ForceCurve
from hapticsub_ros.core.local_model import LocalForceModel, LABEL, Passivity, SIZE
from hapticsub_ros.core.statics.statics import press_force
from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.devices.hand import HandForce
from hapticsub_ros.tools.teleop import energy_to_hand, run_chain

N = (0.0, 0.0, 1.0)


def model(depth0=0.01, force=1.0, k=100.0, stamp=5_000_000_123):
    return LocalForceModel(stamp, (0.0, 0.0, -depth0), (0.0, 0.0, force), (0.0, 0.0, 0.0), N, k)


def test_the_model_is_linear_in_depth_zero_outside_and_never_pulls():
    m = model()
    assert m.force_at(0.0, 0.0, -0.01) == pytest.approx((0.0, 0.0, 1.0))
    assert m.force_at(0.003, 0.0, -0.012)[2] == pytest.approx(1.0 + 100.0 * 0.002)
    assert m.force_at(0.0, 0.0, 0.0001) == (0.0, 0.0, 0.0)        # left the surface
    # Far up towards the surface the linear part would go negative: clamped to zero.
    steep = model(force=0.1, k=1000.0)
    assert steep.force_at(0.0, 0.0, -0.001)[2] == 0.0
    inactive = LocalForceModel(0, (0, 0, -0.01), (0, 0, 1.0), (0, 0, 0), N, 100.0, active=False)
    assert inactive.force_at(0.0, 0.0, -0.01) == (0.0, 0.0, 0.0)


def test_the_model_survives_its_array_layout_and_refuses_bad_arrays():
    m = model()
    values = m.to_list()
    assert len(values) == SIZE
    back = LocalForceModel.from_list(values)
    assert back.stamp_ns == m.stamp_ns and back.force_at(0, 0, -0.011) == m.force_at(0, 0, -0.011)
    bad_cases = [(values[:-1], 'values'), (values[:5] + [math.nan] + values[6:], "'fx'"),
                 (values[:11] + [0.0, 0.0, 2.0] + values[14:], 'unit vector'),
                 (values[:14] + [-1.0] + values[15:], 'negative')]
    for bad, what in bad_cases:
        with pytest.raises(InputError, match=what):
            LocalForceModel.from_list(bad)
    with pytest.raises(InputError, match='label'):
        LocalForceModel.from_list(values, label='something_else')
    assert LABEL in str(LABEL)


def test_the_force_curve_is_the_static_force_and_its_slope():
    """Against an independent static solve at depths between the curve's samples."""
    scene = load_scene('flat_patch')
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    node = scene.contact_node
    curve = ForceCurve.of_node(coarse, node)
    direction = -coarse.vertex_normals()[node]

    def static(depth):   # the reaction along the outward normal
        force, _ = press_force(coarse.copy(), node, depth, direction=direction)
        return float(-(force @ direction))

    for depth in (0.0037, 0.0121, 0.0263):
        assert curve.force(depth) == pytest.approx(static(depth), rel=2e-4)
        h = 1e-5
        slope = (static(depth + h) - static(depth - h)) / (2 * h)
        assert curve.slope(depth) == pytest.approx(slope, rel=5e-3)
    assert curve.force(0.0) == 0.0 and curve.force(-0.01) == 0.0
    assert curve.slope(-1.0) == curve.slope(0.0) > 0.0


def test_the_passivity_observer_sums_the_energy_given_to_the_hand():
    """The observer's W equals an independent sum of F . dx; the controller then takes a
    positive W back when the hand moves."""
    pc = Passivity(max_damping=50.0)
    rng = np.random.default_rng(3)
    xs = np.cumsum(rng.normal(0, 1e-4, (200, 3)), axis=0)
    fs = rng.normal(0, 1.0, (200, 3))
    for k in range(200):
        pc.observe(k * 1e-3, *xs[k])
        pc.commanded(*fs[k])
    assert pc.energy == pytest.approx(energy_to_hand(xs, fs), rel=1e-12)
    # An active environment: a force along the hand's motion, every tick.
    pc = Passivity(max_damping=1e6)
    total = 0.0
    x = 0.0
    for k in range(100):
        pc.observe(k * 1e-3, x, 0.0, 0.0)
        f = pc.control(1.0, 0.0, 0.0, 1e-3)
        pc.commanded(*f)
        total = pc.energy
        x += 1e-4                    # the hand moves along +x at 0.1 m/s
    assert total <= 1e-4 + 1e-12     # at most one tick's worth ahead of the controller
    assert pc.active_steps > 0


def stale_run(mode):
    hand = HandForce(ForceCommand(max_force=8.0, timeout_s=0.05, ramp_s=0.1), mode=mode)
    t0 = 10_000_000_000
    if mode == 'local':
        hand.set_model(model(), t0)
    else:
        hand.set_wrench((0.0, 0.0, 1.0), t0)
    out = []
    for k in range(400):
        out.append(float(hand.update(t0 + k * 1_000_000, (0.0, 0.0, -0.01))[2]))
    return np.array(out)


@pytest.mark.parametrize('mode', ['local', 'echo'])
def test_a_model_or_wrench_older_than_the_timeout_ramps_out(mode):
    out = stale_run(mode)
    assert out[40] > 0.9                                  # fresh, rate-limited up
    assert out[50 + 100 + 2] == 0.0 and np.all(out[155:] == 0.0)   # timeout + ramp


def test_local_tracks_the_current_force_under_delay_and_echo_lags():
    """The local model's targets, offline: at 20 ms one way `local` stays within 2x its own
    0 ms error and 1% of the peak force; `echo` is several times worse."""
    local0 = run_chain(delay_ms=0, mode='local')
    local20 = run_chain(delay_ms=20, mode='local')
    echo20 = run_chain(delay_ms=20, mode='echo', passivity=False)
    assert local20.rms_error <= 2 * local0.rms_error
    assert local20.rms_error <= 0.01 * local20.peak
    assert echo20.rms_error > 5 * local20.rms_error


@pytest.mark.parametrize('delay_ms', [0, 2, 5, 10, 20, 50])
def test_no_press_release_cycle_gives_the_hand_energy(delay_ms):
    """Passivity: with the controller, every cycle's energy into the hand is <= 0 (within
    a tick's worth of numerical noise), at every delay and with 1% loss; echo without it
    creates energy at 20 ms and more (so the check can fail)."""
    for loss in (0.0, 0.01):
        r = run_chain(trajectory='poke', delay_ms=delay_ms, loss=loss, mode='local',
                      cycles=3, ramp_s=0.25, hold_s=0.1, seed=delay_ms)
        assert len(r.cycle_energy) >= 3
        assert max(r.cycle_energy) <= 1e-7, (loss, r.cycle_energy)
    if delay_ms >= 20:
        echo = run_chain(trajectory='poke', delay_ms=delay_ms, mode='echo', passivity=False,
                         cycles=3, ramp_s=0.25, hold_s=0.1)
        assert max(echo.cycle_energy) > 1e-5


def test_the_force_loop_process_renders_models_and_ramps_out_when_fed_nothing(tmp_path):
    """The ROS side feeds the loop through shared memory; when it stops feeding (a stalled
    or dead ROS process), the loop ramps the force out on its own clock."""
    from hapticsub_ros.devices import force_process as fp
    log = tmp_path / 'force.bin'
    spec = ('scripted', dict(trajectory='press', point=[0.0, 0.0, 0.0], normal=[0.0, 0.0, 1.0],
                             depth=0.01, ramp_s=0.2, hold_s=5.0))
    loop = fp.ForceProcess(spec, force_log=str(log), timeout_s=0.05, ramp_s=0.1)
    try:
        loop.go()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and loop.counter(fp.HEAD) < 400:
            time.sleep(0.01)
        samples = loop.samples()
        assert len(samples) >= 300 and samples[-1].position[2] < -0.009
        # Feed models of a 1 N contact at the script's depth for 0.3 s.
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            now = time.time_ns()
            loop.set_model(LocalForceModel(now, (0, 0, -0.01), (0, 0, 1.0), (0, 0, 0), N,
                                        100.0).to_list())
            time.sleep(0.002)
        assert loop.output[2] == pytest.approx(1.0, abs=0.02)
        stopped = time.time_ns()
        time.sleep(0.5)
        assert loop.output[2] == 0.0
    finally:
        loop.close()
    raw = np.fromfile(log, dtype=np.dtype([('t', '<i8'), ('v', '<f8', 6)]))
    after = raw['t'] > stopped + int(0.2e9)     # timeout + ramp + 50 ms
    assert after.any() and np.all(raw['v'][after, 5] == 0.0)
    assert not loop.alive()


def test_the_force_loop_process_ends_with_its_parent(tmp_path):
    """A ROS process killed with SIGKILL leaves no loop behind: the loop sees its parent
    gone, zeroes the force and exits."""
    import subprocess
    import sys
    code = ('import time, sys\n'
            'from hapticsub_ros.devices.force_process import ForceProcess\n'
            "loop = ForceProcess(('scripted', dict(trajectory='press')))\n"
            'print(loop.proc.pid, flush=True)\n'
            'time.sleep(60)\n')
    parent = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and _alive(child):
            time.sleep(0.05)
        assert not _alive(child)
    finally:
        if parent.poll() is None:
            parent.kill()


def _alive(pid):
    import os
    try:
        with open(f'/proc/{pid}/stat') as fh:
            return fh.read().split()[2] != 'Z'
    except FileNotFoundError:
        return False
    except OSError:
        return os.path.exists(f'/proc/{pid}')


def test_the_force_curve_is_computed_once_and_read_back(tmp_path, monkeypatch):
    """ForceCurve.of_node keeps its statics in a file (core/files/disk_cache.py): a second start
    reads the same curve without a solve; another stiffness is another file."""
    from hapticsub_ros.core.statics import lut_calibration
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.force_curve import ForceCurve
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    scene = load_scene('flat_patch')
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    first = ForceCurve.of_node(coarse, scene.contact_node)
    assert len(list((tmp_path / 'hapticsub_ros' / 'force_curves').iterdir())) == 1

    class NoSolve:
        def __init__(self, *_args):
            raise AssertionError('solved again')
    monkeypatch.setattr(lut_calibration, 'Calibrator', NoSolve)
    again = ForceCurve.of_node(coarse, scene.contact_node)
    assert np.array_equal(again.forces, first.forces)
    assert np.array_equal(again.slopes, first.slopes) and again.depth_max == first.depth_max
    for d in np.linspace(-0.001, 1.2 * first.depth_max, 57):
        assert again.force(d) == first.force(d) and again.slope(d) == first.slope(d)
    coarse.node_kh *= 2.0
    with pytest.raises(AssertionError, match='solved again'):
        ForceCurve.of_node(coarse, scene.contact_node)
