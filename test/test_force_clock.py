"""The force path against clocks, samples and limits that others set: the stale watchdog's
clock (a peer's use_sim_time and /clock, a step of the wall clock), a non-finite device
sample on the servo path, and the safety limits that only tighten at run time.

The force at the hand is read from the driver's force_log (the force loop's own process
writes it every tick). Whether it is zero from a bound on is judged without the log's own
times, which a stepped clock could move: the log is read at the bound, and every record
written after that read must be zero.
"""
import math
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import fresh_domain
from ros_helpers import ROOT, stop

from hapticsub_ros.core.local_model import LocalForceModel, Passivity
from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.devices.hand import HandForce
from hapticsub_ros.devices.openhaptics import OpenHapticsStylus
from hapticsub_ros.nodes import interface
from hapticsub_ros.nodes.params import check_changes
from hapticsub_ros.tools.relay import node, read_log

MS = 1_000_000
TIMEOUT_S, RAMP_S = 0.05, 0.1
BOUND_S = TIMEOUT_S + RAMP_S + 0.05       # the force is zero this long after the last model


# -- one non-finite sample on the servo path ----------------------------------------------

class SteppedHD:
    """A device for OpenHapticsStylus's servo step (its `hd`): the tip where the test puts
    it [mm, device frame], the forces set [N, device frame]."""

    def __init__(self):
        self.tip_mm = (0.0, 0.0, 0.0)
        self.forces = []

    def get_transform(self):
        t = np.eye(4)
        t[3, :3] = self.tip_mm
        return t.tolist()

    def get_buttons(self):
        return 0

    def set_force(self, f):
        self.forces.append(f)


def test_one_nan_device_sample_on_the_servo_path_leaves_the_force_following_the_model():
    """The servo loop of the OpenHaptics backend (its step, fed by a stand-in device)
    renders HandForce with the passivity observer on, the hand pressing on. One
    (nan, y, z) sample between finite ones is dropped and counted; the commanded force
    follows the model along the press again and the observer's energy stays finite (it
    was NaN for good, and while the hand moved the force stayed where it was)."""
    hd = SteppedHD()
    frames = []
    stylus = OpenHapticsStylus(hd=hd, device_factory=lambda step: frames.append(step))
    hand = HandForce(ForceCommand(max_force=10.0, timeout_s=TIMEOUT_S, ramp_s=RAMP_S),
                     passivity=True)
    k = 300.0        # [N/m]: a plane at z = 0, normal +z, 3 N at 10 mm; fresh every frame
    model = LocalForceModel(0, (0.0, 0.0, -0.01), (0.0, 0.0, 3.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 1.0), k)

    def source(now_ns, position):
        hand.set_model(model, now_ns)
        return hand.update(now_ns, position)
    stylus.set_force_source(source)

    def press(from_mm, to_mm, frames_n):
        """The tip from `from_mm` to `to_mm` deep in `frames_n` servo frames; the force
        commanded last along stylus_base z [N] (device y)."""
        for i in range(1, frames_n + 1):
            hd.tip_mm = (0.0, -(from_mm + (to_mm - from_mm) * i / frames_n), 0.0)
            frames[0]()
            time.sleep(0.001)
        return hd.forces[-1][1]

    assert press(10.0, 10.0, 40) == pytest.approx(3.0, rel=1e-3)
    hd.tip_mm = (math.nan, -10.0, 0.0)
    frames[0]()
    assert all(math.isfinite(v) for v in hd.forces[-1])
    # Pressing on at 0.1 mm a frame: the model's force there, with the rendered spring's
    # own damping k dx (0.03 N) on top.
    for depth_mm in (15.0, 20.0):
        assert press(depth_mm - 5.0, depth_mm, 50) == pytest.approx(
            k * depth_mm * 1e-3 + k * 1e-4, abs=0.01), depth_mm
        assert math.isfinite(hand.energy)
    assert press(20.0, 20.0, 20) == pytest.approx(6.0, rel=1e-3)
    assert hand.bad_samples == 1
    stylus.close()


def test_the_passivity_observer_refuses_non_finite_steps_and_its_energy_stays_finite():
    pc = Passivity()
    pc.observe(0.0, 0.0, 0.0, 0.0)
    pc.commanded(0.0, 0.0, 1.0)
    pc.observe(0.001, 0.0, 0.0, 0.001)
    energy = pc.energy
    for bad in ((0.002, math.nan, 0.0, 0.0), (0.002, 0.0, math.inf, 0.0),
                (math.nan, 0.0, 0.0, 0.0), (0.002, 0.0, 0.0, 1e308), (0.0011, 0.0, 0.0, -1e200)):
        pc.observe(*bad)
        assert pc.energy == energy, bad
    assert pc.refused == 5
    pc.commanded(math.nan, 0.0, 0.0)      # never sent: does no work
    pc.observe(0.003, 0.0, 0.0, 0.002)
    assert math.isfinite(pc.energy)
    assert pc.energy == pytest.approx(energy)


def test_a_nan_pose_of_a_bag_replay_is_dropped_and_counted_in_the_force_loop(monkeypatch):
    """The timed loop (scripted and bag backends) on a recorded press with one NaN pose:
    the pose is neither rendered nor published (the ring holds the other 199), and the
    count the driver puts on /diagnostics (dropped_device_samples) says 1."""
    import threading
    from multiprocessing import shared_memory
    from hapticsub_ros.devices import force_process as fp
    from hapticsub_ros.devices.bag import BagStylus
    bag = BagStylus(os.path.join(ROOT, 'hapticsub_ros', 'bags', 'press_flat_patch'))
    bag.offsets, bag.positions = bag.offsets[:200], bag.positions[:200].copy()
    bag.positions[50, 0] = math.nan
    monkeypatch.setattr(fp, 'make_backend', lambda spec: bag)
    shm = shared_memory.SharedMemory(create=True, size=fp.SHM_SIZE)
    ints, floats, _stamps, ring = fp.shm_layout(shm.buf)
    try:
        ints[:] = 0
        floats[:] = 0.0
        floats[[fp.F_MAX, fp.F_TIMEOUT, fp.F_RAMP, fp.F_ENABLED]] = (8.0, TIMEOUT_S, RAMP_S,
                                                                     1.0)
        ints[fp.GO] = 1
        loop = fp.ForceLoop(shm.name, ('bag', {}), dict(rate_hz=1000.0, mode='local',
                                                        passivity=True, max_damping=5.0,
                                                        force_log=''), os.getppid())
        thread = threading.Thread(target=loop.run)
        thread.start()
        deadline = time.monotonic() + 30.0
        while not ints[fp.FINISHED] and time.monotonic() < deadline:
            time.sleep(0.01)
        ints[fp.STOP] = 1
        thread.join(10.0)
        assert ints[fp.FINISHED] and ints[fp.HEAD] == 199
        assert np.isfinite(ring[:199]).all()
        assert ints[fp.BAD_SAMPLES] == 1 and math.isfinite(floats[fp.F_ENERGY])
    finally:
        del ints, floats, _stamps, ring
        shm.close()
        shm.unlink()


# -- enable_force ramps the force back in ---------------------------------------------------

def test_enabling_the_force_after_a_disable_ramps_it_in_over_the_ramp_time():
    """A peer may toggle enable_force (no authentication without DDS Security): enabling
    is never a step; the force goes from zero to the model's linearly over ramp_down_s
    (it jumped at the 2000 N/s rate limit: 8 N in 4 ms)."""
    cmd = ForceCommand(max_force=10.0, timeout_s=TIMEOUT_S, ramp_s=RAMP_S)
    t = 0
    for _ in range(20):
        cmd.set_wrench((0.0, 0.0, 8.0), t)
        cmd.update(t)
        t += MS
    assert cmd.output[2] == pytest.approx(8.0)
    cmd.set_enabled(False, t)
    for _ in range(150):
        cmd.set_wrench((0.0, 0.0, 8.0), t)
        cmd.update(t)
        t += MS
    assert cmd.output[2] == 0.0
    cmd.set_enabled(True, t)
    rising = []
    for _ in range(150):
        cmd.set_wrench((0.0, 0.0, 8.0), t)
        rising.append(float(cmd.update(t)[2]))
        t += MS
    steps = np.diff([0.0] + rising)
    assert steps.max() <= 8.0 * MS / (RAMP_S * 1e9) + 1e-9, steps.max()
    assert rising[49] == pytest.approx(4.0, abs=0.1) and rising[-1] == pytest.approx(8.0)


# -- run-time parameter changes --------------------------------------------------------------

def _node(name, **started):
    """What check_changes reads of a node: its table, its start values, its name."""
    table = interface.table(name)
    start = {p.name: p.default for p in table.values() if p.default is not None}
    start.update(started)
    return SimpleNamespace(interface=table, parameter_start=start, get_name=lambda: name)


def _change(target, name, value):
    return check_changes(target, [SimpleNamespace(name=name, value=value)])


@pytest.mark.parametrize('name', ['device_driver', 'simulation'])
def test_use_sim_time_and_names_outside_the_table_are_refused_at_run_time(name):
    ok, reason = _change(_node(name), 'use_sim_time', True)
    assert not ok and "'use_sim_time' cannot change at run time" in reason
    ok, reason = _change(_node(name), 'no_such_limit', 1.0)
    assert not ok and reason == f"'no_such_limit' is not a parameter of {name}: refused at " \
        'run time'


@pytest.mark.parametrize('name, param, start, lower', [
    ('device_driver', 'max_force_n', 8.0, 2.0),
    ('device_driver', 'wrench_timeout_s', 0.05, 0.02),
    ('device_driver', 'ramp_down_s', 0.1, 0.05),
    ('simulation', 'max_jump_m', 0.05, 0.01),
    ('simulation', 'stale_s', 0.2, 0.1)])
def test_a_safety_limit_is_lowered_and_raised_back_to_its_start_value_never_beyond(
        name, param, start, lower):
    target = _node(name, **{param: start})
    assert _change(target, param, lower) == (True, '')
    assert _change(target, param, start) == (True, '')
    ok, reason = _change(target, param, start * 1.5)
    unit = target.interface[param].unit
    assert not ok and f'its start value {start:g} {unit}' in reason, reason


def test_stale_s_started_on_cannot_be_turned_off_but_started_off_takes_any_age():
    ok, reason = _change(_node('simulation', stale_s=0.2), 'stale_s', 0.0)
    assert not ok and "'stale_s' cannot be turned off (0)" in reason
    assert _change(_node('simulation', stale_s=0.0), 'stale_s', 5.0) == (True, '')


def test_the_docs_say_each_safety_limit_is_a_ceiling():
    limits = [p for p in interface.DEVICE_DRIVER + interface.SIMULATION if p.looser]
    assert {p.name for p in limits} == {'max_force_n', 'wrench_timeout_s', 'ramp_down_s',
                                        'max_jump_m', 'stale_s'}
    for p in limits:
        assert 'never beyond' in p.effect and p.effect in interface.markdown(
            'device_driver') + interface.markdown('simulation')


# -- over DDS: a peer's clock, a stepped wall clock, a peer raising a limit ------------------

# A stand-in for an NTP step inside the driver's processes (its ROS process and the force
# loop's, spawned from it): once the file STEP_WALL_CLOCK exists, time.time and
# time.time_ns read 10 s earlier. The ROS clock (rcl, in C) is not moved by it.
SITE_HOOK = 'sitecustomize'      # the module Python imports at start-up from its path
SITECUSTOMIZE = '''
import os
import time

_flag = os.environ.get('STEP_WALL_CLOCK')
if _flag:
    _ns, _s = time.time_ns, time.time
    time.time_ns = lambda: _ns() - 10_000_000_000 if os.path.exists(_flag) else _ns()
    time.time = lambda: _s() - 10.0 if os.path.exists(_flag) else _s()
'''


class _Session:
    """A device driver rendering the 1 N model of test/model_peer.py, and a test node in
    the same fresh domain with a parameter client for the driver."""

    def __init__(self, tmp_path, domain, **env):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        self.peer_env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        self.env = dict(self.peer_env, **env)
        self.log = tmp_path / 'force.bin'
        self.errfile = open(tmp_path / 'driver.err', 'w+')
        self.driver = subprocess.Popen(node(
            'device_driver', force_log=str(self.log), scene="''", trajectory='press',
            depth=0.0, ramp_s=0.01, hold_s=100000.0, wait_subscribers=0, wait_timeout_s=0.0,
            wrench_timeout_s=TIMEOUT_S, ramp_down_s=RAMP_S, passivity=False),
            stdout=self.errfile, stderr=self.errfile, text=True, env=self.env)
        self.peer = None
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('force_clock_check', context=self.context)
        self.params = AsyncParameterClient(self.node, 'device_driver')
        self.statuses = []
        from diagnostic_msgs.msg import DiagnosticArray
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.statuses.extend(m.status), 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds=0.05):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.01, seconds))

    def until(self, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.spin(0.01)
        return True

    def force(self):
        rec = read_log(self.log)[-3:]
        return float(rec['v'][-1, 5]) if len(rec) else -1.0

    def answered(self):
        """Start the peer; True once the driver renders its 1 N."""
        self.peer = subprocess.Popen([sys.executable, os.path.join(ROOT, 'test',
                                                                   'model_peer.py')],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True,
                                     env=self.peer_env)
        while self.peer.stdout.readline().strip() != 'up':
            assert self.peer.poll() is None, 'the peer ended before it was up'
        self.peer.stdin.write('go\n')
        self.peer.stdin.flush()
        return self.until(lambda: abs(self.force() - 1.0) < 1e-9, 30.0)

    def set(self, name, value):
        """Set a driver parameter over its parameter service: (successful, reason)."""
        from rclpy.parameter import Parameter
        assert self.until(self.params.services_are_ready, 20.0)
        future = self.params.set_parameters([Parameter(name, value=value)])
        assert self.until(future.done, 10.0)
        result = future.result().results[0]
        return result.successful, result.reason

    def zero_after_kill(self, during=lambda: None):
        """SIGKILL the peer (its models stop); then whether every force the loop logged
        after BOUND_S (by this process's monotonic clock) was zero, and how many there
        were. `during()` runs meanwhile (a /clock publisher)."""
        killed = time.monotonic()
        self.peer.send_signal(signal.SIGKILL)
        self.peer.wait(10)
        while time.monotonic() < killed + BOUND_S:
            during()
            self.spin(0.005)
        seen = len(read_log(self.log))
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            during()
            self.spin(0.01)
        after = read_log(self.log)[seen:]
        return bool(np.all(after['v'][:, 3:] == 0.0)), len(after), after['v'][:3, 5]

    def close(self):
        if self.peer is not None and self.peer.poll() is None:
            self.peer.kill()
            self.peer.wait(10)
        code = stop(self.driver, timeout_s=60.0)[0]
        self.errfile.flush()
        self.errfile.seek(0)
        err = self.errfile.read()
        self.errfile.close()
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
        return code, err


@pytest.mark.dds
def test_a_peers_use_sim_time_and_future_clock_leave_the_watchdog_alone(tmp_path):
    """A peer sets use_sim_time on the driver and publishes a /clock one day ahead: the
    change is refused with the reason, and once the models stop the force is zero within
    timeout + ramp + 50 ms (the models' stamps were a day ahead: 3 N stayed 13 s on)."""
    from rosgraph_msgs.msg import Clock
    s = _Session(tmp_path, fresh_domain(1))
    clock = s.node.create_publisher(Clock, '/clock', 10)

    def tick_clock():
        msg = Clock()
        msg.clock.sec = int(time.time()) + 86400
        clock.publish(msg)
    try:
        assert s.answered(), s.errfile.name
        refused = s.set('use_sim_time', True)
        for _ in range(30):                         # 0.3 s of models under the peer's clock
            tick_clock()
            s.spin(0.01)
        assert abs(s.force() - 1.0) < 1e-9
        zero, n, first = s.zero_after_kill(during=tick_clock)
        assert n > 50, 'the force loop wrote nothing after the bound'
        assert zero, f'force after timeout + ramp + 50 ms: {first}'
        assert not refused[0] and "'use_sim_time' cannot change at run time" in refused[1]
        assert s.driver.poll() is None
    finally:
        code, err = s.close()
    assert code == 0, err[-3000:]


@pytest.mark.dds
def test_a_wall_clock_stepped_back_in_the_drivers_processes_leaves_the_watchdog_alone(
        tmp_path):
    """The wall clock of the driver's processes (its ROS process and the force loop's)
    steps back 10 s while it renders, as NTP would: once the models stop, the force is
    still zero within timeout + ramp + 50 ms (it stayed on for seconds)."""
    hook = tmp_path / 'hook'
    hook.mkdir()
    (hook / (SITE_HOOK + '.py')).write_text(SITECUSTOMIZE)
    flag = tmp_path / 'stepped'
    path = os.pathsep.join([str(hook)] + [p for p in [os.environ.get('PYTHONPATH')] if p])
    s = _Session(tmp_path, fresh_domain(2), PYTHONPATH=path, STEP_WALL_CLOCK=str(flag))
    try:
        assert s.answered(), s.errfile.name
        flag.touch()                                # the wall clock steps back 10 s
        s.spin(0.3)
        assert abs(s.force() - 1.0) < 1e-9, 'the step itself stopped the force'
        zero, n, first = s.zero_after_kill()
        assert n > 50, 'the force loop wrote nothing after the bound'
        assert zero, f'force after timeout + ramp + 50 ms: {first}'
        assert s.driver.poll() is None
    finally:
        code, err = s.close()
    assert code == 0, err[-3000:]


@pytest.mark.dds
def test_a_peer_cannot_raise_max_force_above_its_start_value(tmp_path):
    """From another node over the parameter service, as a user meets it: max_force_n above
    its start value (8 N) is refused with the ceiling named, and so is a longer wrench
    timeout; lowered to 0.5 N the force follows, raised back to 8 N it is the model's
    1 N again (a peer raised it to 100 N, and the timeout to 10 s)."""
    s = _Session(tmp_path, fresh_domain(3))
    try:
        assert s.answered(), s.errfile.name
        ok, reason = s.set('max_force_n', 100.0)
        assert not ok and reason == ("'max_force_n' cannot rise above its start value 8 N "
                                     'at run time, got 100 N (a ceiling: restart the node '
                                     'to raise it)')
        ok, reason = s.set('wrench_timeout_s', 10.0)
        assert not ok and 'its start value 0.05 s' in reason
        assert s.set('max_force_n', 0.5) == (True, '')
        assert s.until(lambda: abs(s.force() - 0.5) < 1e-9, 10.0), s.force()
        assert s.set('max_force_n', 8.0) == (True, '')
        assert s.until(lambda: abs(s.force() - 1.0) < 1e-9, 10.0), s.force()

        def dropped_samples():
            return [kv.value for st in s.statuses for kv in st.values
                    if kv.key == 'dropped_device_samples']
        assert s.until(dropped_samples, 5.0) and dropped_samples()[-1] == '0'
    finally:
        code, err = s.close()
    assert code == 0, err[-3000:]


@pytest.mark.dds
def test_the_simulation_refuses_a_peers_clock_names_and_looser_limits_over_dds(ros_context):
    """The simulation as a user meets it: from another node over its parameter service,
    use_sim_time, a name outside its table and max_jump_m above its start value are each
    refused with a reason, and the node runs on; a lower max_jump_m is taken."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from ros_helpers import executable, start, wait_for
    sim = start([executable('simulation'), '--ros-args', '-p', 'max_jump_m:=0.05'])
    probe = rclpy.create_node('sim_param_check', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
    client = AsyncParameterClient(probe, 'simulation')

    def change(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert wait_for(future.done, timeout_s=10.0, spin=spin)
        result = future.result().results[0]
        return result.successful, result.reason
    try:
        assert wait_for(client.services_are_ready, timeout_s=60.0, spin=spin)
        ok, reason = change('use_sim_time', True)
        assert not ok and "'use_sim_time' cannot change at run time" in reason, reason
        ok, reason = change('no_such_limit', 1.0)
        assert not ok and ('is not a parameter of simulation' in reason
                           or 'undeclared parameter' in reason), reason
        ok, reason = change('max_jump_m', 0.5)
        assert not ok and 'cannot rise above its start value' in reason, reason
        assert change('max_jump_m', 0.01) == (True, '')
        future = client.get_parameters(['use_sim_time', 'max_jump_m'])
        assert wait_for(future.done, timeout_s=10.0, spin=spin)
        values = [v.bool_value if v.type == 1 else v.double_value
                  for v in future.result().values]
        assert values == [False, 0.01], values
        assert sim.poll() is None
    finally:
        code, _out, err = stop(sim)
        executor.shutdown()
        probe.destroy_node()
    assert code == 0, err[-3000:]
