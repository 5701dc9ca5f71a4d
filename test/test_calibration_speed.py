"""The fast calibration: the bordered Newton solve against Brent's search, the table the same
with one process or two, progress, Ctrl-C, and the tables' recorded inputs (reuse, and the
stale-table refusal at start)."""
import io
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest
import yaml

from hapticsub_ros.calibration.progress import Progress
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.statics.ldl import LdlPattern
from hapticsub_ros.core.files.lut import StaleTable
from hapticsub_ros.core.statics.lut_calibration import Calibrator

from ros_helpers import PACKAGE_DIR, executable

TISSUES = os.path.join(PACKAGE_DIR, 'config', 'tissues')


@pytest.mark.parametrize('tissue', ['paper_default', 'stiff_muscle', 'soft_fat'])
def test_the_quick_table_equals_the_full_search_to_1e_8(tissue):
    """A few depths, one ring count: the bordered Newton solve (every point found by it, no
    fallback) against Brent's search with a full equilibrium solve per trial value."""
    t, scene = load_tissue(tissue), load_scene('flat_patch')
    mesh = scene.build_mesh(t)
    grid = np.array([0.02, 0.3, 0.62, 1.0])
    fast = Calibrator(mesh, scene.contact_node)
    full = Calibrator(mesh, scene.contact_node, solver='brent')
    a, b = fast.run(grid, rings=(2,)), full.run(grid, rings=(2,))
    np.testing.assert_allclose(a.coarse_force, b.coarse_force, rtol=1e-9)
    (key,) = a.fixed_ratio
    np.testing.assert_allclose(a.fixed_ratio[key][0], b.fixed_ratio[key][0], rtol=1e-8)
    np.testing.assert_allclose(a.fixed_ratio[key][1], b.fixed_ratio[key][1], rtol=1e-8)
    area = fast.area(2)
    assert area.newton_points == len(grid) and not area.fallbacks, area.fallbacks
    assert full.area(2).newton_points == 0


def test_the_ldl_factors_solve_and_tell_positive_definite_from_not():
    rng = np.random.default_rng(3)
    import scipy.sparse as sp
    a = sp.random(60, 60, density=0.08, random_state=4)
    spd = (a @ a.T + sp.eye(60)).tocsc()
    pattern = LdlPattern(spd)
    b = rng.normal(size=60)
    factors = pattern.factor(spd)
    assert factors.positive
    np.testing.assert_allclose(spd @ factors.solve(b), b, atol=1e-10)
    shifted = (spd - 1.5 * sp.eye(60) * np.linalg.eigvalsh(spd.toarray()).min()).tocsc()
    assert not pattern.factor(shifted).positive


def _tables(path, scene):
    doc = yaml.safe_load(open(path))['/**']['ros__parameters']['lut'][scene]
    doc.pop('provenance')
    return doc


@pytest.mark.slow
def test_one_process_or_two_write_the_same_table(tmp_path):
    from hapticsub_ros.calibration.job import calibrate_tissue
    out = {}
    for jobs in (1, 2):
        path = tmp_path / f'jobs{jobs}.yaml'
        calibrate_tissue('paper_default', 'hemisphere', output=str(path), rings=(2,),
                         points=40, jobs=jobs, log=lambda *_: None)
        out[jobs] = _tables(path, 'hemisphere')
    assert out[1] == out[2]
    assert out[1]['node_corrections']['ring2']   # the tasks that run on the helper


def test_progress_is_a_line_every_few_seconds_in_a_log_and_a_bar_on_a_terminal():
    now = [0.0]
    lines = []
    p = Progress(lines.append, bar=False, clock=lambda: now[0])
    p.plan(100)
    for i in range(50):
        now[0] += 0.2
        p.advance(1, f'2 rings, x/L {i / 50:.2f}')
    assert 2 <= len(lines) <= 4, lines          # 10 s of work: a line every 3 s
    assert 'calibration 15%: 2 rings, x/L 0.28; about 17 s left' == lines[0], lines
    stream = io.StringIO()
    bar = Progress(lines.append, bar=True, stream=stream, clock=lambda: now[0])
    bar.plan(10)
    now[0] += 1.0
    bar.advance(5, 'contact node, 1 rings, x/L 0.50')
    assert '[##############..............]  50% contact node, 1 rings, x/L 0.50; about 1 s ' \
           'left' in stream.getvalue()


def _helpers_with(marker):
    """PIDs of live processes whose environment holds `marker` (a test's helpers)."""
    found = []
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/environ', 'rb') as fh:
                if marker.encode() in fh.read():
                    found.append(int(pid))
        except OSError:
            continue
    return found


@pytest.mark.slow
def test_ctrl_c_stops_the_calibration_and_leaves_the_file_as_it_was(tmp_path):
    target = tmp_path / 'paper_default.yaml'
    shutil.copy(os.path.join(TISSUES, 'paper_default.yaml'), target)
    before = target.read_bytes()
    marker = f'HAPTICSUB_TEST_MARKER={uuid.uuid4().hex}'
    env = dict(os.environ, **dict([marker.split('=')]))
    proc = subprocess.Popen([executable('hapticsub'), 'calibrate', '--tissue', str(target),
                             '--scene', 'organ_cap', '--force', '--jobs', '2'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = ''
    deadline = time.monotonic() + 120
    while 'calibrating paper_default on organ_cap' not in seen and time.monotonic() < deadline:
        seen += proc.stdout.readline()
    time.sleep(1.0)      # inside the solves, the helper running
    assert len(_helpers_with(marker)) >= 2, 'the helper process never started'
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert 'interrupted; nothing was written' in err and 'Traceback' not in err, err
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ['paper_default.yaml']   # no half-written file
    deadline = time.monotonic() + 10
    while _helpers_with(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _helpers_with(marker), 'a helper process outlived the interrupted calibration'


def _changed_tissue(tmp_path, **constants):
    doc = yaml.safe_load(open(os.path.join(TISSUES, 'paper_default.yaml')))
    doc['/**']['ros__parameters']['tissue'].update(constants)
    path = tmp_path / 'changed.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_changed_constant_makes_the_table_stale_and_the_refusal_names_the_command(tmp_path):
    from hapticsub_ros.core.sim.simulator import build_simulator
    path = _changed_tissue(tmp_path, home_stiffness=75.0)
    with pytest.raises(StaleTable) as err:
        build_simulator(load_scene('flat_patch'), load_tissue(str(path)))
    text = str(err.value)
    assert 'home_stiffness [N/m] 60.0 -> 75.0' in text and str(path) in text
    assert f'hapticsub calibrate --tissue {path} --scene' in text and 'flat_patch' in text


@pytest.mark.dds
def test_the_simulation_node_refuses_a_stale_table_at_start(tmp_path):
    from hapticsub_ros.tools.relay import node
    path = _changed_tissue(tmp_path, mesh_stiffness=90.0)
    result = subprocess.run(node('simulation', scene='flat_patch', tissue=str(path)),
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert 'the table is stale' in result.stderr and 'hapticsub calibrate' in \
        result.stderr, result.stderr[-2000:]


@pytest.mark.slow
def test_an_up_to_date_table_is_not_recomputed(tmp_path):
    target = tmp_path / 'paper_default.yaml'
    shutil.copy(os.path.join(TISSUES, 'paper_default.yaml'), target)
    before = target.read_bytes()
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', str(target),
                             '--scene', 'hemisphere'], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert 'is up to date' in result.stdout and 'nothing recomputed' in result.stdout
    assert target.read_bytes() == before
    doc = yaml.safe_load(before)['/**']['ros__parameters']['lut']
    assert all('fingerprint' in doc[s]['inputs'] for s in ('flat_patch', 'hemisphere',
                                                          'organ_cap'))


@pytest.mark.slow
@pytest.mark.dds
def test_ctrl_c_stops_the_calibration_node_and_it_writes_nothing(tmp_path):
    """A ROS node's Ctrl-C is counted, not raised inside the executor's callback: the job
    asks at every step and stops there (progress.Interrupted)."""
    out = tmp_path / 'out.yaml'
    proc = subprocess.Popen([executable('calibration'), '--ros-args', '-p',
                             'tissue:=paper_default', '-p', 'scene:=organ_cap', '-p',
                             f'output:={out}'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    seen = ''
    deadline = time.monotonic() + 120
    while 'calibrating paper_default on organ_cap' not in seen and time.monotonic() < deadline:
        seen += proc.stdout.readline()
    time.sleep(1.0)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 10.0, 'the calibration ran on after the Ctrl-C'
    assert 'calibration interrupted; nothing was written' in seen + rest, seen + rest
    assert 'Traceback' not in seen + rest
    assert not out.exists() and os.listdir(tmp_path) == []
