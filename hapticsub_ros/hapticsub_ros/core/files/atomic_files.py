"""Every file the package writes goes through `write_bytes` (or its text, JSON, YAML and figure
forms): a reader, a crash, a full disk, a second writer or a planted link never sees or makes
half a file, and never writes through a link to another file.

The steps, each needed:

1. a fresh temporary file in the target's folder, created with O_CREAT | O_EXCL by
   `tempfile.mkstemp` (an unpredictable name: no link can be planted at it beforehand; the
   same folder: the rename below stays on one file system and is atomic);
2. the bytes written, flushed and fsynced, then read back and compared (YAML and JSON also
   parsed back; `check` may validate further);
3. renamed over the target with `os.replace` (a link at the target's name is replaced, not
   followed), and the folder fsynced, so that the rename itself survives a power loss.

On any error the temporary file is removed, the old target is as it was, and a `WriteError`
(a `HapticsubError`: the CLI prints one line and exits 2, a node logs it and exits 1) names
the file. `locked` serialises read-modify-write cycles of one file between processes.
"""
import contextlib
import errno
import fcntl
import io
import json
import os
import stat
import tempfile

import yaml

from hapticsub_ros.core.errors import HapticsubError

YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class WriteError(HapticsubError, OSError):
    """A file could not be written; the message names it, the old file is as it was."""


def _one_line(exc):
    text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    return ' '.join(str(text).split())


def _umask():
    """The process's umask, read without changing it (Linux: /proc), else by setting it."""
    try:
        with open('/proc/self/status', encoding='ascii') as fh:
            for line in fh:
                if line.startswith('Umask:'):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path):
    """The permission bits the written file gets: the old target's, else what open() would
    give a new file (0o666 less the umask); mkstemp's own 0o600 would hide the file."""
    try:
        info = os.stat(path, follow_symlinks=False)
        if stat.S_ISREG(info.st_mode):
            return stat.S_IMODE(info.st_mode)
    except OSError:
        pass
    return 0o666 & ~_umask()


def _parse_back(path, data):
    """Parse `data` as the target's suffix says (.yaml/.yml, .json); others: bytes only."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix in ('.yaml', '.yml'):
        yaml.load(data, Loader=YAML_LOADER)
    elif suffix == '.json':
        json.loads(data)


def _write_all(fd, data):
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _read_all(fd, size):
    os.lseek(fd, 0, os.SEEK_SET)
    chunks, left = [], size + 1      # one byte more: a longer file is caught too
    while left > 0:
        chunk = os.read(fd, left)
        if not chunk:
            break
        chunks.append(chunk)
        left -= len(chunk)
    return b''.join(chunks)


def fsync_folder(folder):
    """Make a rename in `folder` durable; a file system that cannot fsync folders is left."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def write_bytes(path, data, *, check=None):
    """Write `data` (bytes) to `path` atomically; return `path`.

    Parameters
    ----------
    path : str or os.PathLike
        The target; its folder must exist.
    data : bytes
    check : callable, optional
        Called with the temporary file's path before the rename, instead of the parse by
        suffix (a loader that parses and validates); raising keeps the old target (its
        message, in one line, goes into the `WriteError`).

    Raises
    ------
    WriteError
        Naming `path`, when any step fails; no temporary file is left.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{name}.', suffix='.tmp', dir=folder)
        try:
            os.fchmod(fd, _mode_for(path))
            _write_all(fd, data)
            os.fsync(fd)
            if _read_all(fd, len(data)) != data:
                raise WriteError(f'{path}: cannot write: the file read back differs')
        finally:
            os.close(fd)
        if check is None:
            _parse_back(path, data)
        else:
            check(tmp)
        os.replace(tmp, path)
        tmp = None
        fsync_folder(folder)
    except WriteError:
        raise
    except (OSError, ValueError, yaml.YAMLError, HapticsubError) as exc:
        what = 'cannot write' if isinstance(exc, OSError) else 'does not read back'
        text = _one_line(exc) if tmp is None else _one_line(exc).replace(tmp, path)
        raise WriteError(f'{path}: {what}: {text}') from exc
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.remove(tmp)
    return path


def write_text(path, text, *, check=None):
    """Write `text` (UTF-8) to `path` atomically (`write_bytes`)."""
    return write_bytes(path, text.encode('utf-8'), check=check)


def write_json(path, doc, **dump_options):
    """Write `doc` as JSON to `path` atomically (`json.dumps` options pass through)."""
    return write_text(path, json.dumps(doc, **dump_options))


def write_yaml(path, doc, **dump_options):
    """Write `doc` as YAML to `path` atomically (`yaml.safe_dump` options pass through)."""
    return write_text(path, yaml.safe_dump(doc, **dump_options))


def write_figure(path, fig, **savefig_options):
    """Write a matplotlib figure to `path` atomically, in the format its suffix names."""
    buffer = io.BytesIO()
    fmt = os.path.splitext(os.fspath(path))[1].lstrip('.') or 'png'
    fig.savefig(buffer, format=fmt, **savefig_options)
    return write_bytes(path, buffer.getvalue())


def check_writable(path, *, folder=False):
    """Refuse, before any work, a target that cannot be written (`WriteError`, one line).

    `folder=False`: `path` is a file; its folder must exist and be writable, and `path` must
    not be a folder. `folder=True`: `path` is a folder to be created if missing; it, or its
    nearest existing parent, must be a writable folder.
    """
    path = os.path.abspath(os.fspath(path))
    if folder:
        where = path
        while not os.path.exists(where):
            where = os.path.dirname(where)
    else:
        if os.path.isdir(path):
            raise WriteError(f'{path}: cannot write: it is a folder')
        where = os.path.dirname(path)
        if not os.path.exists(where):
            raise WriteError(f'{path}: cannot write: the folder {where} does not exist')
    if not os.path.isdir(where):
        raise WriteError(f'{path}: cannot write: {where} is not a folder')
    if not os.access(where, os.W_OK | os.X_OK):
        raise WriteError(f'{path}: cannot write: the folder {where} is not writable')
    return path


def lock_path(path):
    """The lock file of `path`: `.<name>.lock` beside it."""
    path = os.fspath(path)
    return os.path.join(os.path.dirname(os.path.abspath(path)),
                        f'.{os.path.basename(path)}.lock')


@contextlib.contextmanager
def locked(path):
    """Hold an exclusive advisory lock (flock) on `path`'s lock file while the block runs.

    Every read-modify-write of a file that several processes may update (a tissue file and
    its tables) reads, merges and writes inside this block. The lock file is opened without
    following a link (O_NOFOLLOW) and kept afterwards (removing it would let two processes
    lock two different files of one name).
    """
    name = lock_path(path)
    flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | getattr(os, 'O_NOFOLLOW', 0)
    try:
        fd = os.open(name, flags, 0o666)
    except OSError as exc:
        raise WriteError(f'{path}: cannot lock ({name}): {_one_line(exc)}') from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield name
    finally:
        os.close(fd)    # closing releases the lock
