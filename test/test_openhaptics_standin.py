"""The OpenHaptics backend against a stand-in libHD.

test/libhd_standin/standin_hd.c is a test double of the HD API written from its documented
semantics (not the vendor's code), built here with the system compiler. It runs its own
1 kHz servo thread calling the scheduled callback, serves a scripted tip, and logs every
frame and every force set. Each run is a subprocess: a crash in the servo thread (the
segfault a callback nobody kept alive gave on the real library) fails the test instead of
ending pytest.
"""
import os
import shutil
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))

pytestmark = pytest.mark.skipif(shutil.which('gcc') is None, reason='needs gcc for the stand-in')

RUN = '''
import gc, sys, time
import numpy as np
from hapticsub_ros.devices.openhaptics import OpenHapticsStylus
s = OpenHapticsStylus(device_name='Default Device', library=sys.argv[1])
s.command_force(np.array([0.0, 0.0, float(sys.argv[2])]))
for _ in range(30):          # the garbage collector runs while the servo thread calls in
    gc.collect()
    time.sleep(0.01)
print('position', *s.read(0).position)
print('limits', s.peak_force_n, s.continuous_force_n)
print('errors', s.servo_errors, sorted(s.device_errors.items()))
s.close()
'''


@pytest.fixture(scope='module')
def libhd(tmp_path_factory):
    folder = tmp_path_factory.mktemp('libhd')
    lib = folder / 'libHD.so'
    subprocess.run(['gcc', '-shared', '-fPIC', '-O2', '-pthread', '-o', str(lib),
                    os.path.join(HERE, 'libhd_standin', 'standin_hd.c')], check=True)
    return lib


def run(libhd, tmp_path, force=1.0, **env):
    log = tmp_path / 'device.log'
    result = subprocess.run([sys.executable, '-c', RUN, str(libhd), str(force)],
                            env=dict(os.environ, HDSTANDIN_LOG=str(log),
                                     HDSTANDIN_TIP='10 20 30', **env),
                            capture_output=True, text=True, timeout=120)
    return result, (log.read_text().splitlines() if log.exists() else [])


def forces(lines):
    return [(int(w[1]), *map(float, w[2:])) for w in (l.split() for l in lines)
            if w[0] == 'force']


def test_the_servo_callback_survives_the_garbage_collector_and_forces_reach_the_device(
        libhd, tmp_path):
    """The callback lives as long as the device; poses come in, the commanded force goes
    out inside a frame, in the device frame (stylus_base +z is device +y)."""
    result, lines = run(libhd, tmp_path, force=1.0)
    assert result.returncode == 0, result.stderr[-3000:]
    out = dict(line.split(' ', 1) for line in result.stdout.splitlines())
    # Device (10, 20, 30) mm -> stylus_base (0.01, -0.03, 0.02) m.
    assert [float(v) for v in out['position'].split()] == pytest.approx([0.01, -0.03, 0.02])
    sent = forces(lines)
    assert len(sent) > 50 and all(in_frame == 1 for in_frame, *_ in sent)
    assert (1, 0.0, 1.0, 0.0) in sent
    assert lines.count('begin') == lines.count('end')


def test_the_devices_peak_force_wins_and_shutdown_renders_zero_first(libhd, tmp_path):
    result, lines = run(libhd, tmp_path, force=5.0)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'limits 3.3 0.88' in result.stdout
    sent = forces(lines)
    assert max(fy for _f, _x, fy, _z in sent) == pytest.approx(3.3)
    stop = lines.index('stopped')
    last = [f for f in forces(lines[:stop])][-1]
    assert last[1:] == (0.0, 0.0, 0.0)   # the last frame before the scheduler stopped


@pytest.mark.parametrize('code, text', [('200', 'warm motors (0x200)'),
                                        ('201', 'exceeded max force (0x201)'),
                                        ('302', 'communication error (0x302)'),
                                        ('777', 'unknown HD error (0x777)')])
def test_a_device_error_is_counted_and_the_servo_loop_goes_on(libhd, tmp_path, code, text):
    """pyOpenHaptics' table lacked these codes and raised KeyError in the servo callback on
    every tick, skipping hdEndFrame. Here each is mapped, counted, and frames stay closed."""
    result, lines = run(libhd, tmp_path, HDSTANDIN_ERROR=f'20 {code}')
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"('{text}', 1)" in result.stdout
    assert lines.count('begin') == lines.count('end')
    assert len(forces(lines)) > 50   # it went on


def test_no_device_is_one_line_naming_the_device_and_the_hd_error(libhd, tmp_path):
    result, _lines = run(libhd, tmp_path, HDSTANDIN_NO_DEVICE='1')
    assert result.returncode != 0
    assert "OpenHaptics device 'Default Device' did not initialise: device fault (0x300)" \
        in result.stderr


@pytest.mark.dds
def test_the_driver_with_no_device_exits_1_with_one_line(libhd):
    from ros_helpers import executable
    env = dict(os.environ, LD_LIBRARY_PATH=f"{libhd.parent}:{os.environ.get('LD_LIBRARY_PATH', '')}",
               HDSTANDIN_NO_DEVICE='1')
    result = subprocess.run([executable('device_driver'), '--ros-args', '-p',
                             'backend:=openhaptics'], env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 1, result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        "device_driver: OpenHaptics device 'Default Device' did not initialise: device "
        'fault (0x300)')


@pytest.mark.dds
@pytest.mark.parametrize('backend, loaded', [('scripted', False), ('openhaptics', True)])
def test_the_openhaptics_runtime_is_loaded_only_for_its_backend(libhd, tmp_path, backend,
                                                                 loaded):
    """Leave out what a scene does not need: with the stand-in on the library path, only
    the openhaptics backend loads libHD (the library writes a marker when loaded)."""
    from ros_helpers import executable
    marker = tmp_path / 'loaded'
    env = dict(os.environ, HDSTANDIN_LOADED=str(marker), HDSTANDIN_NO_DEVICE='1',
               LD_LIBRARY_PATH=f"{libhd.parent}:{os.environ.get('LD_LIBRARY_PATH', '')}")
    result = subprocess.run([executable('device_driver'), '--ros-args', '-p',
                             f'backend:={backend}', '-p', 'run_duration_s:=0.3', '-p',
                             'wait_timeout_s:=0.1'], env=env, capture_output=True, text=True,
                            timeout=120)
    assert marker.exists() == loaded
    assert result.returncode == (1 if backend == 'openhaptics' else 0), result.stderr


@pytest.mark.dds
def test_the_whole_chain_presses_the_tissue_and_the_force_reaches_the_device(libhd, tmp_path,
                                                                             ros_context):
    """device_driver on the stand-in device (tip held 5 mm below the flat patch's centre)
    and the simulation over DDS: the device renders the tissue's reaction, in its own frame
    (stylus_base +z is device +y) and units (N); enable_force false takes it to zero at the
    device, through the same servo loop."""
    import numpy as np
    from std_srvs.srv import SetBool
    from ros_helpers import executable, start, stop, wait_for
    from test_nodes import Listener, _call, wait_ready
    log = tmp_path / 'device.log'
    env = dict(os.environ, HDSTANDIN_LOG=str(log), HDSTANDIN_TIP='0 -5 0',
               LD_LIBRARY_PATH=f"{libhd.parent}:{os.environ.get('LD_LIBRARY_PATH', '')}")
    listener = Listener(ros_context)
    spin = lambda: listener.spin()  # noqa: E731
    sim = start([executable('simulation')])
    wait_ready(sim)
    drv = subprocess.Popen([executable('device_driver'), '--ros-args', '-p',
                            'backend:=openhaptics', '-p', 'ramp_down_s:=0.05'], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert listener.spin_until(lambda: len(listener.wrenches) > 500, 60.0)
        wrench = np.linalg.norm(listener.wrenches[-1][2])
        assert 0.2 < wrench < 0.5   # the tissue's reaction at x/L = 1/6
        device = [f for f in forces(log.read_text().splitlines()) if f[0] == 1]
        fx, fy, fz = device[-1][1:]
        assert fy == pytest.approx(wrench, rel=0.02) and abs(fx) < 1e-9 and abs(fz) < 1e-9
        assert _call(listener.node, spin, SetBool, '/device_driver/enable_force',
                     SetBool.Request(data=False)).success
        listener.spin(0.5)
        assert forces(log.read_text().splitlines())[-1][1:] == (0.0, 0.0, 0.0)
        assert _call(listener.node, spin, SetBool, '/device_driver/enable_force',
                     SetBool.Request(data=True)).success
        listener.spin(0.5)
        assert forces(log.read_text().splitlines())[-1][2] == pytest.approx(wrench, rel=0.02)
        # The simulation dies: the stale ramp runs in the device's servo loop, and the
        # device's last frames render zero while the driver goes on.
        sim.kill()
        sim.wait(10)
        assert wait_for(lambda: forces(log.read_text().splitlines())[-1][1:] == (0.0, 0.0, 0.0),
                        timeout_s=10, period_s=0.05)
        assert drv.poll() is None
    finally:
        code, _out, err = stop(drv)
        stop(sim)
        listener.close()
    assert code == 0, err


def test_a_device_that_needs_calibration_is_warned_about_and_offset_and_scale_apply(libhd,
                                                                                    tmp_path):
    """hdCheckCalibration at start; the device-to-stylus_base offset and the workspace
    scale move the reported tip (device (10, 20, 30) mm, scale 2, offset (0, 0, 0.1) m)."""
    code = ('import sys, time; from hapticsub_ros.devices.openhaptics import '
            'OpenHapticsStylus; s = OpenHapticsStylus(library=sys.argv[1], '
            'offset_m=(0.0, 0.0, 0.1), scale=2.0); time.sleep(0.05); '
            'print(s.encoder_calibration); print(*s.read(0).position); s.close()')
    result = subprocess.run([sys.executable, '-c', code, str(libhd)], capture_output=True,
                            text=True, timeout=120,
                            env=dict(os.environ, HDSTANDIN_TIP='10 20 30',
                                     HDSTANDIN_CALIBRATION='5001'))
    assert result.returncode == 0, result.stderr[-2000:]
    calibration, position = result.stdout.splitlines()[-2:]
    assert calibration.startswith('needs update')
    assert [float(v) for v in position.split()] == pytest.approx([0.02, -0.06, 0.14])


@pytest.mark.dds
def test_the_driver_takes_integer_device_offsets_and_warns_about_calibration(libhd):
    from ros_helpers import executable
    env = dict(os.environ, HDSTANDIN_CALIBRATION='5002',
               LD_LIBRARY_PATH=f"{libhd.parent}:{os.environ.get('LD_LIBRARY_PATH', '')}")
    result = subprocess.run([executable('device_driver'), '--ros-args', '-p',
                             'backend:=openhaptics', '-p', 'device_offset_m:=[0, 0, 1]', '-p',
                             'run_duration_s:=0.5'], env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert 'OpenHaptics calibration: needs manual input' in result.stderr
