"""What a node's start-up computes once a machine, kept in files (JSON).

A node start must not recompute what only depends on files that did not change: the point
contact's calibrated spread (seconds), the local force model's static curve (about 0.5 s).
Each is kept under `user_dirs.user_dir(kind)` in a file named by a hash of everything it
depends on (the `key` its caller gives) and of the core package's sources
(`user_dirs.core_digest`, numba's and numpy's versions with them), so a change of the step,
the statics or the calibration makes another name and the old file is ignored. The kernels
that computed a result were compiled from those same sources (core/jit.py).
A file that cannot be read is a miss; one that cannot be written only costs the next start
the computation. Writes go through `atomic_files` (a reader never sees half a file).
"""
import hashlib
import json
import os

from hapticsub_ros.core.files.atomic_files import write_json
from hapticsub_ros.core.user_dirs import core_digest, user_dir

# Bump when what a kept result means changes without a source change of the core.
FORMAT = 1


def path(kind, key):
    """The file of the result of `kind` computed for `key` (a repr-able value)."""
    name = hashlib.sha256(repr((FORMAT, core_digest(), kind, key)).encode()).hexdigest()
    return os.path.join(user_dir(kind), f'{name[:32]}.json')


def read(file):
    """The document kept at `file`, or None."""
    try:
        with open(file, encoding='utf-8') as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def write(file, doc):
    """Keep `doc` at `file`; an unwritable folder is no error."""
    try:
        os.makedirs(os.path.dirname(file), exist_ok=True)
        write_json(file, doc)
    except OSError:     # atomic_files.WriteError too: nothing is left behind
        pass


def array_digest(*arrays):
    """A hash of arrays' bytes (the constants a result depends on)."""
    import numpy as np
    digest = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        digest.update(str(a.dtype).encode() + str(a.shape).encode())
        digest.update(a.tobytes())
    return digest.hexdigest()
