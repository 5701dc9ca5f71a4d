"""The folders the package writes for a user, and the digest of the core's sources that
names what is derived from them.

`core_digest()` hashes every .py file of the core package tree (subpackages included, each
with its path) and numba's and numpy's versions. It names the disk cache's results
(core/files/disk_cache.py) and numba's compiled kernels (`kernel_folder`).

numba's `cache=True` keys a kernel's entry on the source of the kernel's own file only: a
kernel that inlines a helper of another module (`springs.add_home_forces` calls
`laws.home_terms`) loads its old machine code after the helper changed. So the kernels are
cached in a folder named by the digest, `<root>/<digest[:16]>`: any change to any core
module, or another numba or numpy, starts in an empty folder and compiles everything again.
core/jit.py points numba there (`numba.config.CACHE_DIR`) before any kernel is defined.

The root is `user_dir('kernel')`, $ROS_HOME/hapticsub_ros/kernels (ROS_HOME defaults to
~/.ros), beside the disk cache's results and the tables calibration writes: one folder holds
everything the package derives on a machine (removing it costs only recomputation), and
ROS_HOME is what a ROS deployment already points at a writable place (containers, read-only
homes), where the nodes write their logs too; an XDG cache folder would be a second place to
set and to find. A user's own NUMBA_CACHE_DIR is kept, not clobbered: the root is then
$NUMBA_CACHE_DIR/hapticsub_ros, so the kernels stay where that user keeps numba's caches.
A root that cannot be made or written turns numba's cache off (core/jit.py; each process
compiles, with one warning): never numba's own fallback beside the sources, `__pycache__`,
which is keyed on one file.

Old folders are removed at start: a sibling whose name is a digest's, that no running
process uses (each process holds a shared `flock` on its folder's lock file while it runs;
POSIX only, elsewhere nothing is removed) and that was last used (its mtime, touched at
every start) over `MAX_AGE_S` ago or is older than the `KEEP` newest. It is renamed away
first, under the exclusive lock, then deleted; symlinks are never followed, errors are
ignored (on a file system without locks nothing is removed, and the cache is still used). A
process that locked a folder just renamed away sees its lock file's path gone and makes the
folder again, so two starts at once never remove each other's folder.
"""
import errno
import hashlib
import os
import re
import secrets
import shutil
import tempfile
import time

try:
    import fcntl
except ImportError:     # not POSIX: folders are used, never removed
    fcntl = None

KEEP = 8                        # digest folders kept however recent (ours included)
MAX_AGE_S = 7 * 24 * 3600.0     # [s] an unused folder older than this is removed
LOCK = 'in-use.lock'            # shared-locked by every process using its folder
DIGEST_NAME = re.compile(r'[0-9a-f]{16}')
REMOVED_NAME = re.compile(r'[0-9a-f]{16}\.\d+\.[0-9a-f]{8}\.removed')
_DIGEST = []                    # the core's digest, computed once a process
HELD = {}                      # folder -> fd whose shared lock marks it in use (process-wide)


def user_dir(kind):
    """Where calibration writes tables when the package's own files are an install space
    (the next `colcon build` overwrites install/share): $ROS_HOME/hapticsub_ros/<kind>s
    (ROS_HOME defaults to ~/.ros)."""
    home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return os.path.join(home, 'hapticsub_ros', f'{kind}s')


def tree_digest(folder, extra=()):
    """A hash of every .py file under `folder` (its path relative to `folder` and its bytes,
    in sorted order; symlinked folders followed, as Python imports through them, each real
    folder once) and of the strings `extra`."""
    digest = hashlib.sha256(repr(tuple(extra)).encode())
    seen = set()
    for root, dirs, files in os.walk(folder, followlinks=True):
        seen.add(os.path.realpath(root))
        dirs[:] = sorted(d for d in dirs if d != '__pycache__' and
                         os.path.realpath(os.path.join(root, d)) not in seen)
        for name in sorted(f for f in files if f.endswith('.py')):
            path = os.path.join(root, name)
            digest.update(os.path.relpath(path, folder).replace(os.sep, '/').encode() + b'\0')
            with open(path, 'rb') as fh:
                digest.update(hashlib.sha256(fh.read()).digest())
    return digest.hexdigest()


def core_digest():
    """A hash of the core package tree's sources and of numba's and numpy's versions (once a
    process)."""
    if not _DIGEST:
        import numba
        import numpy
        _DIGEST.append(tree_digest(os.path.dirname(os.path.abspath(__file__)),
                                   (f'numba {numba.__version__}', f'numpy {numpy.__version__}')))
    return _DIGEST[0]


def kernel_root():
    """The folder of the kernels' digest folders: $NUMBA_CACHE_DIR/hapticsub_ros when the
    user set NUMBA_CACHE_DIR, else `user_dir('kernel')`."""
    if os.environ.get('NUMBA_CACHE_DIR'):
        return os.path.join(os.environ['NUMBA_CACHE_DIR'], 'hapticsub_ros')
    return user_dir('kernel')


def kernel_folder(root=None, digest=None):
    """The kernels' cache folder for this core, made, held for the process's life and
    touched, with its stale siblings removed.

    Raises OSError when it cannot be made or written (the caller compiles without a cache).
    """
    root = kernel_root() if root is None else root
    folder = os.path.join(root, (digest or core_digest())[:16])
    hold(folder)
    os.utime(folder)
    tempfile.TemporaryFile(dir=folder).close()   # writable: numba's own test of its folder
    remove_stale(root, time.time())
    return folder


def hold(folder):
    """Make `folder` and take a shared lock on its lock file until the process ends (at once
    when it is held already). Raises OSError when that cannot be done."""
    if folder in HELD:
        return
    lock = os.path.join(folder, LOCK)
    for _attempt in range(5):
        try:
            os.makedirs(folder, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except FileNotFoundError:
            continue                             # renamed away between the two
        try:
            _share(fd)
            opened, named = os.fstat(fd), os.stat(lock, follow_symlinks=False)
            if (opened.st_dev, opened.st_ino) == (named.st_dev, named.st_ino):
                HELD[folder] = fd
                return
        except FileNotFoundError:
            pass                                 # renamed away under us: make it again
        except OSError:
            os.close(fd)
            raise
        os.close(fd)
    raise OSError(f'{folder}: removed by another process as often as it was made')


def _share(fd):
    """A shared lock on `fd`, waiting only while a remover renames its folder; none where
    the file system has no locks (then no remover can take one either)."""
    if fcntl is None:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)
    except OSError as exc:
        if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP):
            raise


def remove_stale(root, now, keep=KEEP, max_age_s=MAX_AGE_S):
    """Remove the digest folders under `root` that no process holds and that were last used
    over `max_age_s` [s] before `now` [s, epoch] or are older than the `keep` newest; and
    what a remover left (`*.removed`). Errors are ignored."""
    try:
        entries = [e for e in os.scandir(root) if e.is_dir(follow_symlinks=False)]
        used = sorted(((e.stat(follow_symlinks=False).st_mtime, e.path) for e in entries
                       if DIGEST_NAME.fullmatch(e.name)), reverse=True)
    except OSError:
        return
    for rank, (mtime, path) in enumerate(used):
        aged = now - mtime > max_age_s
        if path not in HELD and (rank >= keep or aged):
            _remove_unheld(path, aged)
    for e in entries:
        if REMOVED_NAME.fullmatch(e.name):
            shutil.rmtree(e.path, ignore_errors=True)


def _remove_unheld(folder, aged):
    """Rename `folder` away and delete it if no process holds its lock; one without a lock
    file (a start that stopped between making it and locking) only when `aged`."""
    if fcntl is None:
        return
    gone = f'{folder}.{os.getpid()}.{secrets.token_hex(4)}.removed'
    try:
        fd = os.open(os.path.join(folder, LOCK), os.O_RDWR | os.O_NOFOLLOW)
    except FileNotFoundError:
        fd = None       # no lock file: being made right now unless it is aged
    except OSError:
        return
    try:
        if fd is None and not aged:
            return
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.rename(folder, gone)
    except OSError:
        return          # in use, or renamed already by another remover
    finally:
        if fd is not None:
            os.close(fd)
    shutil.rmtree(gone, ignore_errors=True)
