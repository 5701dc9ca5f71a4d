"""Bags: regression sessions replay, the check has teeth, reading is robust."""
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from hapticsub_ros.recording.bags import BagError, BagRecorder, pack_haptic_frame, read_frames, \
    read_topic, typestore
from hapticsub_ros.recording.session import SessionWriter, make_session, record_step, \
    replay, sim_settings
from hapticsub_ros.devices.scripted import ScriptedStylus

from ros_helpers import PACKAGE_DIR, ROOT, executable

BAGS = os.path.join(PACKAGE_DIR, 'bags')
SESSIONS = sorted(d for d in os.listdir(BAGS) if os.path.isdir(os.path.join(BAGS, d)))


def test_three_regression_sessions_ship_each_under_two_megabytes():
    assert {'press_flat_patch', 'sweep_hemisphere', 'poke_stiff_muscle'} <= set(SESSIONS)
    for name in SESSIONS:
        folder = os.path.join(BAGS, name)
        size = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
        assert size < 2 * 1024 * 1024, name


@pytest.mark.slow
@pytest.mark.parametrize('name', SESSIONS)
def test_regression_session_replays_within_tolerance(name):
    result = subprocess.run([executable('hapticsub'), 'replay', os.path.join(BAGS, name),
                             '--check'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'replay matches' in result.stdout


def _recipes():
    """{bag: argv} of the `made with` column of bags/README.md."""
    out = {}
    with open(os.path.join(BAGS, 'README.md'), encoding='utf-8') as fh:
        for line in fh:
            cells = [c.strip().strip('`') for c in line.split('|')]
            if len(cells) > 2 and cells[2].startswith('hapticsub make-session'):
                out[cells[1]] = cells[2].split()[1:]
    return out


@pytest.mark.slow
@pytest.mark.parametrize('name', SESSIONS)
def test_the_readme_command_re_makes_the_session_with_the_same_input_and_forces(name,
                                                                                 tmp_path):
    """The scripted stylus is built once (ScriptedStylus.for_scene) for the driver, the
    sessions and the demo: the commands in bags/README.md still make the shipped bags'
    input exactly, and, with the tissue file the bag embeds (its table may be older than
    config/tissues/), the same forces."""
    from hapticsub_ros.tools.cli import main as cli
    from hapticsub_ros.recording.bags import bag_info
    argv = _recipes()[name]
    argv[1] = str(tmp_path / name)
    tissue = tmp_path / 'tissue.yaml'
    tissue.write_text(bag_info(os.path.join(BAGS, name))[1]['hapticsub.tissue'])
    if '--tissue' in argv:
        argv[argv.index('--tissue') + 1] = str(tissue)
    else:
        argv += ['--tissue', str(tissue)]
    assert cli(argv) == 0
    import json
    settings = json.loads(bag_info(os.path.join(BAGS, name))[1].get('hapticsub.settings',
                                                                    '{}'))
    for hand in settings.get('instruments', ['']):   # each hand's frames, a two-hand bag
        topic = f'{hand}/haptic/frame' if hand else 'haptic/frame'
        made = read_frames(argv[1], topic)
        shipped = read_frames(os.path.join(BAGS, name), topic)
        assert np.array_equal(made['stylus'], shipped['stylus'])
        peak = np.abs(shipped['force']).max()
        np.testing.assert_allclose(made['force'], shipped['force'], rtol=0, atol=1e-12 * peak)


def test_the_two_hand_session_grasps_lifts_and_presses_beside_and_a_change_is_caught():
    """grasp_two_hands: the left hand's grasp pulls (its force points down while lifted) as
    much as a press of the same depth pushes, the right presses 60 mm away, and 1% more
    damping fails its replay (the table's inputs hold the spring constants fixed)."""
    bag = os.path.join(BAGS, 'grasp_two_hands')
    left = read_frames(bag, 'left/haptic/frame')
    right = read_frames(bag, 'right/haptic/frame')
    events = [m.event for _, m in read_topic(bag, 'left/haptic/event')]
    assert ['grasp', 'ungrasp'] == [e for e in events if e in ('grasp', 'ungrasp', 'slip')]
    pull, push = left['force'][:, 2].min(), left['force'][:, 2].max()
    assert pull < -0.3 and abs(pull / push + 1) < 5e-3
    assert right['force'][:, 2].max() > 0.3
    assert np.abs(right['stylus'][:, 0] - 0.06).max() < 1e-9

    def damper(_scene, tissue):
        tissue.damping *= 1.01
    r = replay(bag, sim_override=damper)
    assert r['first_bad'] is not None and r['max_error'] > 10 * r['tolerance']


def test_sweep_session_moves_the_contact():
    events = [m.event for _, m in read_topic(os.path.join(BAGS, 'sweep_hemisphere'),
                                             'haptic/event')]
    assert events[0] == 'subdivide' and events[-1] == 'coarsen'
    assert events.count('resubdivide') >= 2


def test_replay_check_fails_when_a_spring_constant_changes_by_one_percent(capsys):
    def stiffer(_scene, tissue):
        tissue.mesh_stiffness *= 1.01
    r = replay(os.path.join(BAGS, 'press_flat_patch'), sim_override=stiffer)
    assert r['first_bad'] is not None
    assert r['max_error'] > 100 * r['tolerance']


@pytest.mark.parametrize('change', ['home_b', 'relax_tau'])
def test_the_relaxing_session_catches_a_change_of_its_laws(change):
    """The stiffening, relaxing tissue's bag: its force falls over the hold, and a 1%
    longer relaxation time is caught by the forces; 1% more stiffening already by the
    table, which was calibrated for the other b_h (stale: refused with the command that
    refreshes it)."""
    import dataclasses
    from hapticsub_ros.core.files.lut import StaleTable
    bag = os.path.join(BAGS, 'press_liver_relaxing')
    frames = read_frames(bag, 'haptic/frame')
    force = np.linalg.norm(frames['force'], axis=1)
    peak = int(np.argmax(force))
    assert force[peak + 900] < 0.93 * force[peak]      # held at the same depth, relaxing

    def changed(_scene, tissue):
        tissue.law = dataclasses.replace(tissue.law,
                                         **{change: getattr(tissue.law, change) * 1.01})
    if change == 'home_b':
        with pytest.raises(StaleTable, match='home_stiffening'):
            replay(bag, sim_override=changed)
        return
    r = replay(bag, sim_override=changed)
    assert r['first_bad'] is not None and r['max_error'] > 100 * r['tolerance']


def test_replay_check_prints_the_first_difference_and_exits_one(tmp_path):
    bag = tmp_path / 'session'
    shutil.copytree(os.path.join(BAGS, 'press_flat_patch'), bag)
    meta_path = bag / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    custom = meta['rosbag2_bagfile_information']['custom_data']
    custom['hapticsub.tissue'] = custom['hapticsub.tissue'].replace(
        'home_stiffness: 60.0', 'home_stiffness: 60.6')
    meta_path.write_text(yaml.safe_dump(meta))
    result = subprocess.run([executable('hapticsub'), 'replay', str(bag), '--check'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert 'first difference at step' in result.stdout
    assert 'max force error' in result.stdout


def test_haptic_frame_packing_is_byte_identical_to_rosbags():
    ts = typestore()
    t = ts.types
    msg = t['hapticsub_interfaces/msg/HapticFrame'](
        stamp=t['builtin_interfaces/msg/Time'](sec=12, nanosec=345),
        stylus=t['geometry_msgs/msg/Point'](x=0.1, y=-0.2, z=0.3),
        force=t['geometry_msgs/msg/Vector3'](x=1.0, y=2.0, z=3.0), contact_node=-1,
        depth=0.004, rings=2, kh_area=55.0, km_area=44.0, step_time_us=12.5, energy=1e-3)
    expected = bytes(ts.serialize_cdr(msg, 'hapticsub_interfaces/msg/HapticFrame'))
    packed = pack_haptic_frame(12, 345, (0.1, -0.2, 0.3), (1.0, 2.0, 3.0), -1, 0.004, 2,
                               55.0, 44.0, 12.5, 1e-3)
    assert packed == expected


def test_sqlite3_session_round_trips(tmp_path):
    bag = tmp_path / 'sq'
    steps = make_session(str(bag), 'flat_patch', ScriptedStylus.for_scene(
        'flat_patch', trajectory='poke', depth=0.005, frequency_hz=5.0, cycles=1),
        storage='sqlite3')
    assert any(f.endswith('.db3') for f in os.listdir(bag))
    r = replay(str(bag))
    assert r['steps'] == steps and r['first_bad'] is None


@pytest.mark.slow
def test_a_mesh_file_scene_session_carries_its_mesh(tmp_path):
    bag = tmp_path / 'organ'
    make_session(str(bag), 'organ_cap', ScriptedStylus.for_scene(
        'organ_cap', trajectory='poke', depth=0.004, frequency_hz=5.0, cycles=1))
    r = replay(str(bag))
    assert r['first_bad'] is None and r['peak_force'] > 0.1


@pytest.mark.parametrize('background', [False, True])
def test_recorder_segments_every_second_and_reads_back_whole(tmp_path, background):
    bag = tmp_path / 'seg'
    rec = BagRecorder(str(bag), segment_s=0.2, background=background)
    rec.add_topic('haptic/frame', 'hapticsub_interfaces/msg/HapticFrame')
    for k in range(60):
        rec.write('haptic/frame', 1_000_000_000 + k * 10_000_000, pack_haptic_frame(
            1, k, (0.0, 0.0, float(k)), (0.0, 0.0, 1.0), 0, 0.0, 0, 1.0, 1.0, 1.0, 0.0))
        if k == 30:
            rec.add_topic('late/topic', 'std_msgs/msg/String')  # while the thread writes
            rec.write_message('late/topic', 1_000_000_000 + k * 10_000_000,
                              rec.store.types['std_msgs/msg/String'](data='late'))
        time.sleep(0.01)
    rec.close()
    assert rec.counts == {'haptic/frame': 60, 'late/topic': 1} and rec.dropped == 0
    files = [f for f in os.listdir(bag) if f.endswith('.mcap')]
    assert len(files) >= 2
    frames = read_frames(str(bag))
    np.testing.assert_array_equal(frames['stylus'][:, 2], np.arange(60))
    assert [m.data for _, m in read_topic(str(bag), 'late/topic')] == ['late']


def test_background_recorder_counts_what_overflows_its_queue_and_keeps_the_rest(tmp_path):
    rec = BagRecorder(str(tmp_path / 'q'), background=True, max_queue=10)
    rec.add_topic('haptic/frame', 'hapticsub_interfaces/msg/HapticFrame')
    frame = pack_haptic_frame(1, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0, 0.0, 0, 1.0, 1.0,
                              1.0, 0.0)
    with rec._lock:  # the writer thread is held: the queue fills
        for k in range(25):
            rec.write('haptic/frame', 10**9 + k, frame)
    rec.close()
    assert rec.dropped == 15 and rec.counts['haptic/frame'] == 10
    assert len(read_frames(str(tmp_path / 'q'))['stamp_ns']) == 10


def test_background_recorder_failure_reaches_the_caller(tmp_path):
    rec = BagRecorder(str(tmp_path / 'f'), background=True)
    rec.add_topic('haptic/frame', 'hapticsub_interfaces/msg/HapticFrame')
    with pytest.raises(KeyError):
        rec.write('no/such/topic', 1, b'')
    with rec._lock:
        rec._queue.append(('haptic/frame', 1, b'not a frame'))
        rec._topics['haptic/frame'] = 'not/a/Type'  # the segment cannot be opened
    deadline = time.monotonic() + 10
    while rec._error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(BagError, match='background writing failed'):
        rec.write('haptic/frame', 2, b'')
    with pytest.raises(BagError, match=str(tmp_path / 'f')):
        rec.close()


CRASHER = """
import sys, time
from hapticsub_ros.recording.bags import BagRecorder, pack_haptic_frame
rec = BagRecorder(sys.argv[1], segment_s=0.25)
rec.add_topic('haptic/frame', 'hapticsub_interfaces/msg/HapticFrame')
k = 0
while True:
    rec.write('haptic/frame', 10**9 + k * 10**6, pack_haptic_frame(
        1, k, (0.0, 0.0, float(k)), (0.0, 0.0, 1.0), 0, 0.0, 0, 1.0, 1.0, 1.0, 0.0))
    k += 1
    if k == 200:
        print('written', flush=True)
    time.sleep(0.002)
"""


def test_a_killed_recorder_loses_at_most_the_last_segment(tmp_path):
    bag = tmp_path / 'crash'
    proc = subprocess.Popen([sys.executable, '-c', CRASHER, str(bag)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == 'written'

    def closed_frames():  # what the closed segments hold so far (the writer goes on)
        try:
            return len(read_frames(str(bag))['stamp_ns'])
        except Exception:  # noqa: BLE001 - a segment being opened right now
            return 0
    # Kill once 200 frames are on disk in closed segments, however slow the machine: a
    # fixed sleep was a bet on how many 0.25 s segments a loaded child had closed.
    deadline = time.monotonic() + 120
    while closed_frames() < 200 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    frames = read_frames(str(bag))
    z = frames['stylus'][:, 2]
    np.testing.assert_array_equal(z, np.arange(len(z)))  # a clean prefix, nothing torn
    assert len(z) >= 200


def test_metadata_without_optional_fields_still_reads(tmp_path):
    bag = tmp_path / 'lean'
    shutil.copytree(os.path.join(BAGS, 'poke_stiff_muscle'), bag)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    for key in ('files', 'compression_format', 'compression_mode', 'ros_distro'):
        info.pop(key, None)
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    assert len(read_frames(str(bag))['stamp_ns']) == 1301
    info.pop('custom_data')
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match="custom_data lacks 'hapticsub.scene'"):
        replay(str(bag))


@pytest.mark.parametrize('damage', ['truncated', 'garbage', 'no metadata'])
def test_damaged_bag_gives_a_clear_error_not_a_traceback(tmp_path, damage):
    bag = tmp_path / 'broken'
    shutil.copytree(os.path.join(BAGS, 'poke_stiff_muscle'), bag)
    data_file = next(bag / f for f in os.listdir(bag) if f.endswith('.mcap'))
    if damage == 'truncated':
        data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    elif damage == 'garbage':
        data_file.write_bytes(b'\x89not an mcap file at all' * 100)
    else:
        (bag / 'metadata.yaml').unlink()
    result = subprocess.run([executable('hapticsub'), 'replay', str(bag), '--check'],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert 'Traceback' not in result.stderr
    assert str(bag) in result.stderr


def test_a_bag_is_never_overwritten(tmp_path):
    with pytest.raises(BagError, match='already exists'):
        BagRecorder(str(tmp_path))


def test_recorded_area_constants_are_the_table_values_at_the_recorded_depth(tmp_path):
    from hapticsub_ros.core.files.config import load_tissue
    from hapticsub_ros.core.files.lut import LookupTable
    make_session(str(tmp_path / 'p'), 'flat_patch', ScriptedStylus.for_scene(
        'flat_patch', trajectory='press', ramp_s=0.3, hold_s=0.1))
    frames = read_frames(str(tmp_path / 'p'))
    tissue = load_tissue('paper_default')
    lut = LookupTable.for_scene(tissue, 'flat_patch')
    pressed = np.flatnonzero((frames['contact'] >= 0) & (frames['depth'] > 0.003))
    assert len(pressed) > 100
    for i in pressed[::50]:
        kh, km = lut(2, frames['depth'][i] / 0.03, 6)
        assert frames['kh_area'][i] == pytest.approx(kh * tissue.home_stiffness, rel=1e-9)
        assert frames['km_area'][i] == pytest.approx(km * tissue.mesh_stiffness, rel=1e-9)
    idle = frames['contact'] < 0
    np.testing.assert_allclose(frames['kh_area'][idle], tissue.home_stiffness)


@pytest.mark.slow
def test_session_bags_carry_the_contact_models_and_replay_checks_them(tmp_path, monkeypatch):
    """The local force model sent with each wrench is recorded (one per step) and
    `replay --check` recomputes it; a change that leaves the forces alone but alters the
    model (here its stiffness) fails the check."""
    from hapticsub_ros.tools.cli import main as cli
    from hapticsub_ros.core.sim import force_curve
    bag = tmp_path / 'press'
    steps = make_session(str(bag), 'flat_patch', ScriptedStylus.for_scene(
        'flat_patch', trajectory='press', ramp_s=0.2, hold_s=0.1))
    r = replay(str(bag))
    assert r['models'] == steps and r['models_ok'] and r['model_max_error'] == 0.0
    from hapticsub_ros.recording.bags import bag_info
    topics, _ = bag_info(str(bag))   # the workspace's generated types, under their new names
    assert topics['tissue/local_force_model'][0] == 'hapticsub_interfaces/msg/LocalForceModel'
    assert topics['haptic/frame'][0] == 'hapticsub_interfaces/msg/HapticFrame'
    assert 'tissue/force_model' not in topics
    slope = force_curve.ForceCurve.slope
    monkeypatch.setattr(force_curve.ForceCurve, 'slope',
                        lambda self, depth: 1.001 * slope(self, depth))
    r = replay(str(bag))
    assert r['first_bad'] is None and not r['models_ok']
    assert cli(['replay', str(bag), '--check']) == 1


@pytest.mark.slow
def test_a_session_recorded_with_overrides_replays_with_them(tmp_path):
    """The simulation node's `contact`, `rings` and `integrator` override the scene file the
    bag embeds: a bag recorded with contact:=node on a scene that says point (a slide, where
    the two differ) carries the settings, and its replay builds the same simulator."""
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    scene = load_scene('flat_patch')
    tissue = load_tissue(scene.tissue)
    assert scene.contact == 'point'
    sim = build_simulator(scene, tissue, contact_kind='node', rings=1, method='implicit')
    path = str(tmp_path / 'override')
    writer = SessionWriter(path, scene, tissue, settings=sim_settings(sim))
    tips = [(-0.02, 0.0, 1e-3 - 6e-3 * min(1.0, k / 200)) for k in range(300)]
    tips += [(-0.02 + 1e-4 * k, 0.0, -5e-3) for k in range(400)]
    try:
        for k, tip in enumerate(tips):
            now = 1_700_000_000_000_000_000 + k * 1_000_000
            force = sim.step(np.array(tip))
            record_step(writer, sim, now, now, np.array(tip), force, 0.0)
    finally:
        writer.close()
    result = replay(path)
    assert result['first_bad'] is None, result
    # The same frames on the scene's own point contact are another session.
    assert replay(path, sim_override=lambda sc, _t: setattr(sc, 'contact', 'point'))[
        'first_bad'] is None   # settings win over the embedded scene ...
    recorded = read_frames(path)['force']
    other = build_simulator(scene, tissue)
    forces = np.array([other.step(np.array(t)) for t in tips])
    assert np.abs(forces - recorded).max() > 1e-3 * np.abs(recorded).max()  # ... which differs
