"""Compiled kernels follow the core's sources (core/jit.py, core/user_dirs.py)."""
import errno
import fcntl
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from hapticsub_ros.core import user_dirs

from ros_helpers import PACKAGE_DIR

# One kernel call: springs.add_home_forces inlines laws.home_terms (another module) for a
# stiffening home spring (b != 0). Prints the force [N], numba's cache hits and its folder.
HOME_FORCE = '''
import json
import numpy as np
from hapticsub_ros.core import springs
out = np.zeros((1, 3))
springs.add_home_forces(np.array([[0.0, 0.0, -0.01]]), np.zeros((1, 3)), np.array([60.0]),
                        out, 30.0)
stats = springs.add_home_forces.stats
print(json.dumps([out[0, 2], sum(stats.cache_hits.values()), stats.cache_path,
                  springs.__file__]))
'''
HOME_TERMS_C = '    c = kh * grown / (b * s)\n'


@pytest.fixture
def package_copy(tmp_path):
    """A copy of the Python package (no compiled files) and an environment whose every user
    folder is under tmp_path, so numba's cache and the disk cache are the test's own."""
    src = os.path.join(PACKAGE_DIR, 'hapticsub_ros')
    dst = tmp_path / 'src' / 'hapticsub_ros'
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns('__pycache__'))
    env = {k: v for k, v in os.environ.items() if not k.startswith('NUMBA_')}
    env.update(PYTHONPATH=str(tmp_path / 'src'), HOME=str(tmp_path / 'home'),
               ROS_HOME=str(tmp_path / 'ros_home'), XDG_CACHE_HOME=str(tmp_path / 'xdg'))
    return dst, env


def home_force(env, cwd):
    out = subprocess.run([sys.executable, '-c', HOME_FORCE], env=env, cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.splitlines()[-1]), out.stderr


def test_a_kernel_recompiles_when_a_helper_it_inlines_from_another_module_changes(
        package_copy, tmp_path):
    pkg, env = package_copy
    (force, first_hits, folder, module), _ = home_force(env, tmp_path)
    assert module.startswith(str(pkg)) and force > 0.0
    (again, again_hits, _, _), _ = home_force(env, tmp_path)
    laws = pkg / 'core' / 'laws.py'
    text = laws.read_text()
    assert text.count(HOME_TERMS_C) == 1
    laws.write_text(text.replace(HOME_TERMS_C, '    c = 2.0 * kh * grown / (b * s)\n'))
    (doubled, edited_hits, _, _), _ = home_force(env, tmp_path)
    assert doubled == pytest.approx(2.0 * force, rel=1e-12)     # the new physics
    assert (first_hits, again_hits, edited_hits) == (0, 1, 0)  # the cache still serves
    assert again == force
    assert folder.startswith(str(tmp_path / 'ros_home' / 'hapticsub_ros' / 'kernels'))


def test_an_unwritable_cache_folder_compiles_without_a_cache_and_warns(package_copy,
                                                                      tmp_path):
    pkg, env = package_copy
    blocker = tmp_path / 'not_a_folder'
    blocker.write_text('')
    env['ROS_HOME'] = str(blocker)        # $ROS_HOME/hapticsub_ros/... cannot be made
    (force, hits, folder, _), err = home_force(env, tmp_path)
    assert force > 0.0 and hits == 0 and folder is None
    assert 'not_a_folder' in err and "numba's kernel cache is off" in err
    compiled = [f for _root, _dirs, files in os.walk(pkg) for f in files
                if f.endswith(('.nbi', '.nbc'))]
    assert compiled == []                 # nothing cached beside the sources either


def test_a_users_numba_cache_dir_is_kept_as_the_root(monkeypatch, tmp_path):
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'mine'))
    assert user_dirs.kernel_root() == str(tmp_path / 'mine' / 'hapticsub_ros')
    monkeypatch.delenv('NUMBA_CACHE_DIR')
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros'))
    assert user_dirs.kernel_root() == str(tmp_path / 'ros' / 'hapticsub_ros' / 'kernels')


def test_the_digest_covers_every_source_of_the_tree_and_the_versions(tmp_path):
    tree = tmp_path / 'tree'
    top = (tree / 'top').with_suffix('.py')
    sub = (tree / 'sub' / 'inner').with_suffix('.py')            # a subpackage's module
    (tree / 'sub' / '__pycache__').mkdir(parents=True)
    top.write_text('x = 1\n')
    sub.write_text('y = 1\n')

    def digest(numba='numba 1'):
        return user_dirs.tree_digest(tree, (numba,))
    first = digest()
    (tree / 'sub' / '__pycache__' / 'inner.cpython-311.pyc').write_bytes(b'\0')
    (tree / 'notes.txt').write_text('not a source')
    assert digest() == first and digest('numba 2') != first
    sub.write_text('y = 2\n')
    assert digest() != first
    sub.write_text('y = 1\n')
    sub.rename(sub.with_name('moved' + sub.suffix))      # the same bytes, another module
    moved = digest()
    assert moved != first
    (tmp_path / 'elsewhere').mkdir()
    (tree / 'sub' / 'linked').symlink_to(tmp_path / 'elsewhere')    # a linked subpackage
    (tree / 'sub' / 'loop').symlink_to(tree / 'sub')                # walked once
    assert digest() == moved
    ((tmp_path / 'elsewhere' / 'deep').with_suffix('.py')).write_text('z = 1\n')
    assert digest() != moved


def test_the_core_digest_is_the_core_trees_with_numbas_and_numpys_versions():
    import numba
    import numpy
    core = os.path.dirname(user_dirs.__file__)
    assert user_dirs.core_digest() == user_dirs.tree_digest(
        core, (f'numba {numba.__version__}', f'numpy {numpy.__version__}'))


@pytest.fixture
def release():
    """Drop the locks this process took on test folders."""
    before = set(user_dirs.HELD)
    yield
    for folder in set(user_dirs.HELD) - before:
        os.close(user_dirs.HELD.pop(folder))


def _folder(root, name, age_s=0.0, lock=True):
    path = root / name
    path.mkdir()
    (path / 'core_0123').mkdir()
    (path / 'core_0123' / 'k.nbi').write_bytes(b'\0')
    if lock:
        (path / user_dirs.LOCK).write_text('')
    stamp = time.time() - age_s
    os.utime(path, (stamp, stamp))
    return path


def test_old_unused_folders_are_removed_and_used_or_foreign_ones_kept(tmp_path, release):
    week = user_dirs.MAX_AGE_S
    old = _folder(tmp_path, 'b' * 16, 2 * week)
    used = _folder(tmp_path, 'c' * 16, 2 * week)       # another process holds it
    other = _folder(tmp_path, 'numba_of_someone', 2 * week)
    broken = _folder(tmp_path, 'd' * 16, 2 * week, lock=False)
    starting = _folder(tmp_path, 'e' * 16, 0.0, lock=False)   # made, not locked yet
    leftover = _folder(tmp_path, f'{"f" * 16}.123.0badcafe.removed', 0.0)
    outside = _folder(tmp_path, 'outside', 2 * week)
    link = tmp_path / ('1' * 16)
    link.symlink_to(outside)
    os.utime(link, (time.time() - 2 * week,) * 2, follow_symlinks=False)
    holder = os.open(used / user_dirs.LOCK, os.O_RDWR)
    fcntl.flock(holder, fcntl.LOCK_SH)
    try:
        ours = user_dirs.kernel_folder(str(tmp_path), 'a' * 16)
    finally:
        os.close(holder)
    assert ours == str(tmp_path / ('a' * 16)) and os.path.isdir(ours)
    assert not old.exists() and not broken.exists() and not leftover.exists()
    assert used.exists() and other.exists() and starting.exists()
    assert (tmp_path / ('1' * 16)).is_symlink() and (outside / 'core_0123' / 'k.nbi').exists()
    assert sorted(os.listdir(tmp_path)) == sorted(
        ['a' * 16, 'c' * 16, 'e' * 16, '1' * 16, 'numba_of_someone', 'outside'])


def test_only_the_newest_folders_are_kept(tmp_path, release):
    names = [f'{k:016x}' for k in range(user_dirs.KEEP + 3)]
    for age, name in enumerate(reversed(names)):     # names[0] oldest
        _folder(tmp_path, name, 60.0 * (age + 1), lock=name != names[0])
    user_dirs.kernel_folder(str(tmp_path), 'a' * 16)
    # ours is the newest; of the others the KEEP - 1 newest stay, and one without a lock
    # file (a start between making its folder and locking it) unless it is a week old
    assert sorted(os.listdir(tmp_path)) == sorted(['a' * 16, names[0]]
                                                  + names[-(user_dirs.KEEP - 1):])


def test_a_folder_renamed_away_while_a_start_locks_it_is_made_again(tmp_path, monkeypatch,
                                                                    release):
    """Starts at once: a remover renames the folder between this start's open of the lock
    file and its lock, and another start makes it again; this start must hold the folder at
    its path, not the removed one."""
    folder = tmp_path / ('a' * 16)
    real = fcntl.flock
    raced = []

    class Racing:
        LOCK_SH, LOCK_EX, LOCK_NB = fcntl.LOCK_SH, fcntl.LOCK_EX, fcntl.LOCK_NB

        @staticmethod
        def flock(fd, op):
            if op == fcntl.LOCK_SH and not raced:
                raced.append(True)
                os.rename(folder, tmp_path / 'removed')
                folder.mkdir()
                (folder / user_dirs.LOCK).write_text('')
            return real(fd, op)

    monkeypatch.setattr(user_dirs, 'fcntl', Racing)
    user_dirs.hold(str(folder))
    assert raced and folder.is_dir()
    fd = user_dirs.HELD[str(folder)]
    assert os.fstat(fd).st_ino == os.stat(folder / user_dirs.LOCK).st_ino
    probe = os.open(folder / user_dirs.LOCK, os.O_RDWR)
    try:
        with pytest.raises(BlockingIOError):       # held: a remover cannot take it
            real(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(probe)


# A start, then removals of everything but the newest folder, over and over, while other
# such processes do the same; at the end its own folder must still be its and writable.
START_AND_REMOVE = '''
import os, sys, time
from hapticsub_ros.core import user_dirs
root, digest = sys.argv[1], sys.argv[2]
folder = user_dirs.kernel_folder(root, digest)
for k in range(300):
    user_dirs.remove_stale(root, time.time(), keep=1, max_age_s=0.0)
    with open(os.path.join(folder, f'{k % 7}.nbi'), 'w') as fh:   # as numba writes
        fh.write('x')
held = os.fstat(user_dirs.HELD[folder]).st_ino
assert held == os.stat(os.path.join(folder, user_dirs.LOCK)).st_ino
print('ok')
'''


def test_starts_at_once_never_remove_each_others_folders(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.path.join(PACKAGE_DIR))
    procs = [subprocess.Popen([sys.executable, '-c', START_AND_REMOVE, str(tmp_path),
                               f'{k:016x}'], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(4)]
    results = [p.communicate(timeout=120) for p in procs]
    assert [(p.returncode, out.strip()) for p, (out, _err) in zip(procs, results)] == \
        [(0, 'ok')] * 4, [err[-2000:] for _out, err in results]
    # a folder whose process ended may be removed by those still running; nothing else is left
    assert set(os.listdir(tmp_path)) <= {f'{k:016x}' for k in range(4)}


def test_a_file_system_without_locks_keeps_the_cache_and_removes_nothing(tmp_path,
                                                                        monkeypatch, release):
    old = _folder(tmp_path, 'b' * 16, 2 * user_dirs.MAX_AGE_S)

    class NoLocks:
        LOCK_SH, LOCK_EX, LOCK_NB = fcntl.LOCK_SH, fcntl.LOCK_EX, fcntl.LOCK_NB

        @staticmethod
        def flock(_fd, _op):
            raise OSError(errno.ENOLCK, 'No locks available')

    monkeypatch.setattr(user_dirs, 'fcntl', NoLocks)
    assert user_dirs.kernel_folder(str(tmp_path), 'a' * 16) == str(tmp_path / ('a' * 16))
    assert old.exists()
