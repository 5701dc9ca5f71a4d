"""A session bag's metadata (rosbag2 custom_data): the fields the replay, the report and
make-session write and read, each checked when read.

A bag never chooses a path: its names are plain names (no separator, no `.` or `..`, no
NUL or other control character, at most 255 characters), which the replay shows and keys
tables by; it writes the files it needs under fixed names in a folder of its own. Every
value is a string, and an error prints no more of one than `core.errors.shown` does.
"""
import json
import os

from hapticsub_ros.core.choices import CONTACTS, INTEGRATORS
from hapticsub_ros.core.errors import shown
from hapticsub_ros.recording.bags import BagError

SCENE_NAME = 'hapticsub.scene_name'
TISSUE_NAME = 'hapticsub.tissue_name'
SCENE = 'hapticsub.scene'            # the scene file's full text
TISSUE = 'hapticsub.tissue'          # the tissue file's full text
MESH = 'hapticsub.mesh'              # a mesh_file scene's mesh (OBJ or ASCII PLY text)
MESH_NAME = 'hapticsub.mesh_name'    # 'mesh.obj' or 'mesh.ply': only its extension is used
SETTINGS = 'hapticsub.settings'      # JSON: recording/session.sim_settings
MESH_EXTENSIONS = ('.obj', '.ply')


def plain_name(where, what, name):
    """`name` when it is a plain name a bag may carry, else a BagError naming `where` and
    `what` (a metadata field, or the file key the name comes from)."""
    if not (isinstance(name, str) and 0 < len(name) <= 255 and name.isprintable()
            and name not in ('.', '..') and '/' not in name and '\\' not in name
            and os.sep not in name and not os.path.isabs(name)):
        raise BagError(f'{where}: {what} must be a plain name (no path, no separator, not '
                       f'"..", printable, 1-255 characters), got {shown(name)}')
    return name


def label(custom, key):
    """A bag's `key` to print in a report: its string cut to 80 characters, or its bounded
    repr ('?' without)."""
    value = custom.get(key, '?')
    return value[:80] if isinstance(value, str) and value.isprintable() else shown(value)


def text(path, custom, key):
    """The string a bag's `key` holds: a BagError when missing or of another type."""
    if key not in custom:
        raise BagError(f"{path}: metadata custom_data lacks {key!r} (not a hapticsub "
                       'session bag, or recorded without --embed)')
    value = custom[key]
    if not isinstance(value, str):
        raise BagError(f'{path}: metadata {key!r} must be a string, got {shown(value)}')
    return value


def name_of(path, custom, key, default):
    """The plain name a bag's `key` holds (`default` without it)."""
    return plain_name(path, f'metadata {key!r}', custom.get(key, default))


def mesh_extension(path, custom):
    """The extension ('.obj' or '.ply') of the mesh a bag embeds, from `MESH_NAME`."""
    name = name_of(path, custom, MESH_NAME, 'mesh.obj')
    ext = os.path.splitext(name)[1].lower()
    if ext not in MESH_EXTENSIONS:
        raise BagError(f'{path}: metadata {MESH_NAME!r} must end in .obj or .ply, got '
                       f'{shown(name)}')
    return ext


def settings_of(path, custom):
    """The bag's `SETTINGS` as a dict ({} without), its instruments a list of names."""
    raw = custom.get(SETTINGS, '{}')
    try:
        settings = json.loads(raw) if isinstance(raw, str) else None
    except (ValueError, RecursionError):
        settings = None
    if not isinstance(settings, dict):
        raise BagError(f'{path}: metadata {SETTINGS!r} must be a JSON object, got '
                       f'{shown(raw)}')
    names = settings.get('instruments')
    if names is not None and not (isinstance(names, list) and names
                                  and all(isinstance(n, str) for n in names)):
        raise BagError(f"{path}: metadata {SETTINGS!r}: 'instruments' must be a list of "
                       f'names, got {shown(names)}')
    for key, allowed in (('rings', lambda v: v == 'auto' or type(v) is int),
                         ('integrator', lambda v: v in INTEGRATORS),
                         ('contact', lambda v: v in CONTACTS),
                         ('tool_radius', lambda v: type(v) in (int, float)
                          and 0.0 <= v < float('inf'))):
        value = settings.get(key)
        if value is not None and not allowed(value):
            raise BagError(f'{path}: metadata {SETTINGS!r}: {key!r} cannot be '
                           f'{shown(value)}')
    return settings
