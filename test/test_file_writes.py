"""Every file the package writes is written whole or not at all: a link planted at a
temporary name, two writers at once, a full disk, a missing or unwritable folder; and two
calibrations of one tissue on two scenes keep both tables (core/files/atomic_files.py)."""
import builtins
import dataclasses
import errno
import os
import re
import shutil
import subprocess
import sys
import threading

import pytest
import yaml

from hapticsub_ros.calibration import identify_job, job
from hapticsub_ros.core.files import disk_cache
from hapticsub_ros.core.files.atomic_files import locked
from hapticsub_ros.core.files.config import load_tissue
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.files.tissue_files import lut_to_document, write_tissue
from hapticsub_ros.recording.bags import BagRecorder, pack_haptic_frame, read_frames

from ros_helpers import PACKAGE_DIR, executable

SHIPPED = os.path.join(PACKAGE_DIR, 'config', 'tissues', 'paper_default.yaml')
VICTIM = 'the victim: nothing may write here\n'


@pytest.fixture
def tissue_copy(tmp_path):
    """A copy of the shipped paper_default tissue file (with its tables) in tmp_path."""
    path = tmp_path / 'T.yaml'
    shutil.copyfile(SHIPPED, path)
    return path


def _luts(tissue):
    return {name: lut_to_document(t) for name, t in tissue.lut.items()}


def _plant(folder, names):
    """Links at `names` in `folder`, all to one victim file outside it; the victim."""
    victim = folder.parent / f'{folder.name}_victim.txt'
    victim.write_text(VICTIM)
    for name in names:
        os.symlink(victim, folder / name)
    return victim


def _write_cache(path):
    disk_cache.write(str(path), {'x': [1.0, 2.0]})
    assert disk_cache.read(str(path)) == {'x': [1.0, 2.0]}


def _write_bag_metadata(path):
    rec = BagRecorder(str(path))
    rec.add_topic('haptic/frame', 'hapticsub_interfaces/msg/HapticFrame')
    return rec


def test_a_link_planted_at_a_temporary_name_is_not_written_through(tmp_path, tissue_copy):
    pid = os.getpid()
    victim = _plant(tmp_path, ['T.yaml.tmp', f'T.yaml.{pid}.tmp', '.T.yaml.tmp'])
    tissue = load_tissue(str(tissue_copy))
    write_tissue(str(tissue_copy), tissue, _luts(tissue))
    assert load_tissue(str(tissue_copy)).lut.keys() == tissue.lut.keys()
    cache = tmp_path / 'cache.json'
    _plant(tmp_path, ['cache.json.tmp', f'cache.json.{pid}.tmp'])
    _write_cache(cache)
    assert victim.read_text() == VICTIM


def test_a_link_planted_in_a_bag_folder_is_not_written_through(tmp_path):
    rec = _write_bag_metadata(tmp_path / 'bag')
    victim = _plant(tmp_path / 'bag', ['metadata.yaml.tmp', f'metadata.yaml.{os.getpid()}.tmp'])
    rec.write('haptic/frame', 10**9, pack_haptic_frame(
        1, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0, 0.0, 0, 1.0, 1.0, 1.0, 0.0))
    rec.close()
    assert victim.read_text() == VICTIM
    assert len(read_frames(str(tmp_path / 'bag'))['stamp_ns']) == 1


WRITER = """
import dataclasses, sys
from hapticsub_ros.core.files.config import load_tissue
from hapticsub_ros.core.files.tissue_files import write_tissue
source, target, description, times = sys.argv[1:]
tissue = dataclasses.replace(load_tissue(source), description=description)
print('ready', flush=True)
sys.stdin.readline()
for _ in range(int(times)):
    write_tissue(target, tissue, {})
"""


def test_two_overlapping_writers_leave_one_whole_document(tmp_path, tissue_copy):
    """Two processes write one tissue file 300 times each at once, two documents of other
    lengths: the file is whole, one of the two, and alone in its folder."""
    target, descriptions = tmp_path / 'W.yaml', ['short', 'long ' * 400]
    tissue, expected = load_tissue(str(tissue_copy)), []
    for k, text in enumerate(descriptions):
        write_tissue(str(tmp_path / f'ref{k}.yaml'),
                     dataclasses.replace(tissue, description=text), {})
        expected.append((tmp_path / f'ref{k}.yaml').read_bytes())
    writers = [subprocess.Popen([sys.executable, '-c', WRITER, str(tissue_copy), str(target),
                                 text, '300'], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for text in descriptions]
    for w in writers:
        assert w.stdout.readline() == 'ready\n', w.stderr.read()
    for w in writers:
        w.stdin.write('go\n')
        w.stdin.flush()
    for w in writers:
        _, err = w.communicate(timeout=300)
        assert w.returncode == 0, err[-2000:]
    assert target.read_bytes() in expected
    yaml.safe_load(target.read_text())
    assert sorted(os.listdir(tmp_path)) == ['T.yaml', 'W.yaml', 'ref0.yaml', 'ref1.yaml']


def _full_disk(monkeypatch, folder):
    """Writes into `folder` stop after half their bytes with ENOSPC, through os.write and
    through files opened for writing, as a full disk does."""
    folder = str(folder)
    real_write, real_open = os.write, builtins.open

    def inside(fd):
        try:
            return os.readlink(f'/proc/self/fd/{fd}').startswith(folder)
        except OSError:
            return False

    def write(fd, data):
        if inside(fd):
            real_write(fd, bytes(data[:len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[:len(data) // 2])
            self.fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    def open_(file, mode='r', *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        if any(m in mode for m in 'wax+') and str(file).startswith(folder):
            return Full(fh)
        return fh

    monkeypatch.setattr(os, 'write', write)
    monkeypatch.setattr(builtins, 'open', open_)


def test_a_full_disk_is_one_line_and_leaves_the_old_file_and_nothing_else(
        tmp_path, tissue_copy, monkeypatch):
    tissue = load_tissue(str(tissue_copy))
    before, listing = tissue_copy.read_bytes(), sorted(os.listdir(tmp_path))
    _full_disk(monkeypatch, tmp_path)
    with pytest.raises(HapticsubError) as info:
        write_tissue(str(tissue_copy), tissue, {})
    text = str(info.value)
    assert '\n' not in text and text.startswith(str(tissue_copy)) and 'No space left' in text
    monkeypatch.undo()
    assert tissue_copy.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == listing


def test_a_full_disk_loses_no_cache_file_and_leaves_nothing(tmp_path, monkeypatch):
    cache = tmp_path / 'cache.json'
    _write_cache(cache)
    _full_disk(monkeypatch, tmp_path)
    disk_cache.write(str(cache), {'y': 1})      # a cache that cannot be written: no error
    monkeypatch.undo()
    assert disk_cache.read(str(cache)) == {'x': [1.0, 2.0]}
    assert os.listdir(tmp_path) == ['cache.json']


def _no_solve(monkeypatch):
    """Calibrator (every solve starts from one) and the fit fail the test when reached."""
    def reached(*args, **kwargs):
        raise AssertionError('the solve started before the output was checked')
    monkeypatch.setattr(job, 'Calibrator', reached)
    monkeypatch.setattr(identify_job, 'fit_curve', reached)


def _unwritable_targets(tmp_path):
    a_file = tmp_path / 'plain_file'
    a_file.write_text('not a folder\n')
    return [tmp_path / 'missing' / 'T.yaml', a_file / 'T.yaml', tmp_path]


def test_a_missing_output_folder_is_refused_before_the_solve(tmp_path, tissue_copy,
                                                              monkeypatch):
    _no_solve(monkeypatch)
    for target in _unwritable_targets(tmp_path):
        with pytest.raises(HapticsubError, match=f'^{re.escape(str(target))}: cannot write'):
            job.calibrate_tissue(str(tissue_copy), 'flat_patch', output=str(target))
    with pytest.raises(HapticsubError, match='cannot write'):
        job.calibrate_tissue(str(tissue_copy), 'flat_patch', output=str(tmp_path / 'o.yaml'),
                             report_dir=str(tmp_path / 'plain_file' / 'report'))
    curve = os.path.join(PACKAGE_DIR, 'config', 'curves')
    curve = os.path.join(curve, sorted(os.listdir(curve))[0])
    for target in _unwritable_targets(tmp_path):
        with pytest.raises(HapticsubError, match=f'^{re.escape(str(target))}: cannot write'):
            identify_job.identify_tissue(curve, 'flat_patch', 'mine', output=str(target))
    with pytest.raises(HapticsubError, match='cannot write'):
        identify_job.identify_tissue(curve, 'flat_patch', 'mine',
                                     output=str(tmp_path / 'mine.yaml'),
                                     report=str(tmp_path / 'missing' / 'report_file'))


@pytest.mark.skipif(os.geteuid() == 0, reason='root writes into a folder of mode 0o555')
def test_an_unwritable_output_folder_is_refused_before_the_solve(tmp_path, tissue_copy,
                                                                  monkeypatch):
    _no_solve(monkeypatch)
    folder = tmp_path / 'ro'
    folder.mkdir(mode=0o555)
    with pytest.raises(HapticsubError, match='is not writable'):
        job.calibrate_tissue(str(tissue_copy), 'flat_patch', output=str(folder / 'T.yaml'))


def test_the_cli_refuses_a_missing_output_folder_in_one_line_before_the_solve(tmp_path):
    out = tmp_path / 'missing' / 'T.yaml'
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', 'paper_default',
                             '--scene', 'flat_patch', '--output', str(out), '--rings', '1',
                             '--points', '40', '--jobs', '1'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        f'hapticsub calibrate: {out}: cannot write: the folder {out.parent} does not exist']
    assert 'calibrating' not in result.stdout


@pytest.mark.dds
def test_the_calibration_node_refuses_a_missing_output_folder_before_the_solve(tmp_path):
    out = tmp_path / 'missing' / 'T.yaml'
    result = subprocess.run([executable('calibration'), '--ros-args', '-p', 'scene:=flat_patch',
                             '-p', f'output:={out}', '-p', 'rings:=[1]', '-p', 'points:=40'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stderr
    assert f'{out}: cannot write: the folder {out.parent} does not exist' in result.stderr
    assert 'calibrating' not in result.stdout + result.stderr


@pytest.mark.dds
@pytest.mark.parametrize('name', ['simulation', 'device_driver'])
def test_a_node_whose_stats_file_cannot_be_written_says_so_in_one_line(tmp_path, name):
    stats = tmp_path / 'missing' / 'stats.json'
    result = subprocess.run([executable(name), '--ros-args', '-p', 'run_duration_s:=1',
                             '-p', f'stats_file:={stats}'], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert 'Traceback' not in result.stderr, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if str(stats) in line]
    assert len(lines) == 1 and 'cannot write' in lines[0], result.stderr[-2000:]


@pytest.mark.slow
def test_two_calibrations_of_one_tissue_on_two_scenes_keep_both_tables(tmp_path, tissue_copy):
    """Both run at once as `hapticsub calibrate`; each re-reads the file under its lock
    before merging its table, so the one that writes last keeps the other's."""
    def calibrate(scene):
        return subprocess.Popen([executable('hapticsub'), 'calibrate', '--tissue',
                                 str(tissue_copy), '--scene', scene, '--rings', '1',
                                 '--points', '40', '--jobs', '1'],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = [calibrate('flat_patch'), calibrate('hemisphere')]
    for run in runs:
        out, err = run.communicate(timeout=600)
        assert run.returncode == 0, err[-2000:]
    tables = load_tissue(str(tissue_copy)).lut
    for scene in ('flat_patch', 'hemisphere'):
        assert sorted(tables[scene].kh_scale) == [1], scene     # the new one-ring tables
        assert len(tables[scene].x_over_l) == 40, scene
    assert sorted(os.listdir(tmp_path)) == ['.T.yaml.lock', 'T.yaml']


def test_the_merge_keeps_a_table_written_meanwhile_and_refuses_changed_constants(
        tissue_copy):
    start = load_tissue(str(tissue_copy))
    table = lut_to_document(start.lut['flat_patch'])
    meanwhile = {n: t for n, t in _luts(start).items() if n != 'hemisphere'}
    meanwhile['other_scene'] = table           # what another calibration wrote there
    write_tissue(str(tissue_copy), start, meanwhile)
    job.merge_and_write(str(tissue_copy), start, 'flat_patch', table)
    assert {'other_scene', 'flat_patch', 'hemisphere'} <= set(load_tissue(
        str(tissue_copy)).lut)
    edited = dataclasses.replace(start, home_stiffness=2 * start.home_stiffness)
    write_tissue(str(tissue_copy), edited, {})
    before = tissue_copy.read_bytes()
    with pytest.raises(HapticsubError, match='constants changed during the calibration'):
        job.merge_and_write(str(tissue_copy), start, 'flat_patch', table)
    assert tissue_copy.read_bytes() == before


def _waits_on(lock_file, thread):
    """True once /proc/locks shows a blocked flock on `lock_file`; False if `thread`
    ended first (then nothing waited for the lock)."""
    inode = f':{os.stat(lock_file).st_ino} '
    while thread.is_alive():
        with open('/proc/locks', encoding='ascii') as fh:
            if any('->' in line and inode in line for line in fh):
                return True
        thread.join(0.01)
    return False


def test_the_merge_waits_for_the_lock_and_reads_the_file_after_it(tissue_copy):
    """A merge started while another writer holds the file's lock waits, then merges into
    what that writer left (the read is under the lock, not before it)."""
    start = load_tissue(str(tissue_copy))
    table = lut_to_document(start.lut['flat_patch'])
    with locked(tissue_copy) as lock_file:
        merge = threading.Thread(target=job.merge_and_write,
                                 args=(str(tissue_copy), start, 'flat_patch', table))
        merge.start()
        assert _waits_on(lock_file, merge), 'the merge did not wait for the lock'
        write_tissue(str(tissue_copy), start, dict(_luts(start), written_meanwhile=table))
    merge.join()
    assert 'written_meanwhile' in load_tissue(str(tissue_copy)).lut


def test_a_written_file_keeps_the_old_files_mode_or_gets_opens(tmp_path, tissue_copy):
    tissue = load_tissue(str(tissue_copy))
    os.chmod(tissue_copy, 0o640)
    write_tissue(str(tissue_copy), tissue, {})
    assert os.stat(tissue_copy).st_mode & 0o777 == 0o640
    mask = os.umask(0o027)
    try:
        write_tissue(str(tmp_path / 'new.yaml'), tissue, {})
    finally:
        os.umask(mask)
    assert os.stat(tmp_path / 'new.yaml').st_mode & 0o777 == 0o640


def test_a_link_planted_at_the_lock_name_is_refused(tmp_path):
    victim = _plant(tmp_path, ['.T.yaml.lock'])
    with pytest.raises(HapticsubError, match='cannot lock'):
        with locked(tmp_path / 'T.yaml'):
            pass
    assert victim.read_text() == VICTIM


def test_a_figure_is_written_whole_in_its_suffixs_format(tmp_path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from hapticsub_ros.core.files.atomic_files import write_figure
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    write_figure(tmp_path / 'f.png', fig, dpi=50)
    write_figure(tmp_path / 'f.svg', fig)
    plt.close(fig)
    assert (tmp_path / 'f.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert b'<svg' in (tmp_path / 'f.svg').read_bytes()[:400]
    assert sorted(os.listdir(tmp_path)) == ['f.png', 'f.svg']


if __name__ == '__main__':
    sys.exit(pytest.main([__file__]))
