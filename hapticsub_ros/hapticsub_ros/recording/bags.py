"""rosbag2 recording and replay through rosbags (no rosbag2 wheel exists).

Bags are mcap (default) or sqlite3 rosbag2 folders that any rosbag2 reader opens. The
workspace's own types (hapticsub_interfaces' HapticFrame, SubdivisionEvent,
LocalForceModel) are registered with rosbags' typestore from their .msg files; every
connection of a bag carries its type's full definition and RIHS01 type hash, so that
`ros2 bag play` and Foxglove decode it without this package. Bags recorded before the
types moved call them hapticsub_ros/msg/<Name>: those names are registered too, for replay.

Flush policy: a recording is written in segments of `segment_s` seconds (default 1 s). Each
segment is a finished storage file, moved into the bag folder and listed in metadata.yaml
(rewritten atomically) when it closes; so a crash (even SIGKILL) loses at most the segment
being written, that is at most the last second. SIGINT and SIGTERM close the last segment.

With `background=True` the caller's `write` only queues the bytes (about a microsecond); a
writer thread appends them and closes segments, so that the 10-30 ms a segment's close
takes (metadata YAML, file moves) never lands in a haptic callback.
"""
import collections
import functools
import os
import shutil
import struct
import tempfile
import threading
import time

import numpy as np
import yaml

from hapticsub_ros.core.files.atomic_files import write_text
from hapticsub_ros.core.files.config import YAML_LOADER, package_root
from hapticsub_ros.core.errors import HapticsubError, shown

STORAGES = ('mcap', 'sqlite3')
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
PACKAGE_TYPES = ('HapticFrame', 'SubdivisionEvent', 'LocalForceModel')
INTERFACES = 'hapticsub_interfaces'
OLD_PACKAGE = 'hapticsub_ros'    # where bags of the last release say the types are
OLD_TYPES = ('HapticFrame', 'SubdivisionEvent')   # the types those bags hold


class BagError(HapticsubError, RuntimeError):
    """A bag that cannot be read or written; the message names the bag."""


def msg_folder():
    """hapticsub_interfaces' msg/ folder: the workspace's source, else its install share."""
    source = os.path.join(os.path.dirname(package_root()), INTERFACES, 'msg')
    if os.path.isdir(source):
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory(INTERFACES), 'msg')
    except (ImportError, LookupError):
        raise BagError(f'{INTERFACES} is not installed (no {source}, and the ament index '
                       f'does not know it): build the workspace with colcon') from None


@functools.lru_cache(maxsize=1)
def _definitions():
    from rosbags.typesys import get_types_from_msg
    types = {}
    for name in PACKAGE_TYPES:
        with open(os.path.join(msg_folder(), f'{name}.msg'), encoding='utf-8') as fh:
            text = fh.read()
        for package in (INTERFACES, OLD_PACKAGE) if name in OLD_TYPES else (INTERFACES,):
            types.update(get_types_from_msg(text, f'{package}/msg/{name}'))
    return types


def typestore():
    """The Jazzy typestore of rosbags with the workspace's types registered (under their
    old names too: bags of the last release)."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(_definitions())
    return store


# CDR (little endian) of HapticFrame, packed by hand: it is written every haptic step, and
# rosbags' generic serialiser costs tens of microseconds. test_bags.py checks the bytes
# against rosbags' serialisation, test_interfaces.py against the generated class's (rclpy).
_FRAME = struct.Struct('<4s iI 3d 3d i 4x d i 4x d d d d')
_CDR_LE = b'\x00\x01\x00\x00'


def pack_haptic_frame(sec, nanosec, stylus, force, contact, depth, rings, kh, km, step_us,
                      energy):
    """CDR bytes of one hapticsub_interfaces/msg/HapticFrame."""
    return _FRAME.pack(_CDR_LE, sec, nanosec, stylus[0], stylus[1], stylus[2], force[0],
                       force[1], force[2], contact, depth, rings, kh, km, step_us, energy)


class BagRecorder:
    """Writes CDR messages of a few topics into a new rosbag2 folder, segment by segment.

    Parameters
    ----------
    path : str
        Bag folder to create (must not exist).
    storage : str
        'mcap' or 'sqlite3'.
    segment_s : float
        Segment length [s]: at most this much is lost in a crash.
    custom_data : dict of str -> str
        Stored in metadata.yaml (scene and tissue of a session, for its replay).
    background : bool
        Write from a thread of its own (see the module doc). Messages still queued beyond
        `max_queue` are dropped and counted in `dropped`; a failure of the thread is raised
        as BagError by the next `write` and by `close`.
    """

    def __init__(self, path, *, storage='mcap', segment_s=1.0, custom_data=None,
                 background=False, max_queue=200_000):
        if storage not in STORAGES:
            raise BagError(f'{path}: storage must be one of {STORAGES}, got {storage!r}')
        if os.path.exists(path):
            raise BagError(f'{path}: already exists (a bag is never overwritten)')
        os.makedirs(path)
        self.path = path
        self.storage = storage
        self.segment_ns = int(segment_s * 1e9)
        self.custom_data = {k: str(v) for k, v in (custom_data or {}).items()}
        # Rendered once: metadata.yaml is rewritten at every segment close, and dumping a
        # 200 KB tissue file each time holds the GIL for milliseconds (libyaml is not
        # released). Its lines go under the same top-level key as the rest (see below).
        self._custom_yaml = ''
        if self.custom_data:
            text = yaml.dump({'rosbag2_bagfile_information': {'custom_data': self.custom_data}},
                             Dumper=_DUMPER, sort_keys=False, default_flow_style=False)
            self._custom_yaml = text.split('\n', 1)[1]
        self.store = typestore()
        self._topics = {}
        self._writer = None
        self._connections = {}
        self._segments = []
        self._segment_started = None
        self.counts = {}
        self.dropped = 0
        self._lock = threading.Lock()  # the writer thread against add_topic
        self._error = None
        self._thread = None
        if background:
            self._queue = collections.deque()
            self._max_queue = int(max_queue)
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
            self._thread.start()

    def _run(self):
        try:
            while True:
                stopping = self._stop.wait(0.005)
                queue = self._queue
                while queue:
                    self._write_now(*queue.popleft())
                if stopping:
                    return
        except Exception as exc:  # reported to the caller by write() and close()
            self._error = BagError(f'{self.path}: background writing failed '
                                   f'({type(exc).__name__}: {exc})')

    def add_topic(self, topic, msgtype):
        """Declare `topic` with ROS type `msgtype` ('geometry_msgs/msg/PoseStamped')."""
        with self._lock:
            if topic not in self._topics:
                self._topics[topic] = msgtype
                self.counts[topic] = 0
                if self._writer is not None:
                    self._connections[topic] = self._writer.add_connection(
                        topic, msgtype, typestore=self.store)

    def _open_segment(self):
        from rosbags.rosbag2 import StoragePlugin, Writer
        index = len(self._segments)
        folder = tempfile.mkdtemp(prefix=f'.segment{index}_', dir=self.path)
        os.rmdir(folder)  # rosbags creates it
        plugin = StoragePlugin.MCAP if self.storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(folder, version=9, storage_plugin=plugin)
        # custom_data goes into the bag's own metadata.yaml only (written here with
        # libyaml): through each segment's rosbags metadata it was parsed and re-dumped in
        # pure Python at every segment close, 0.7 s a second with a 200 KB tissue file.
        self._writer.open()
        self._segment_folder = folder
        self._connections = {t: self._writer.add_connection(t, m, typestore=self.store)
                             for t, m in self._topics.items()}
        self._segment_started = time.monotonic_ns()

    def _close_segment(self):
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None
        with open(os.path.join(self._segment_folder, 'metadata.yaml')) as fh:
            meta = yaml.load(fh, Loader=YAML_LOADER)['rosbag2_bagfile_information']
        name = os.path.basename(self.path.rstrip(os.sep))
        ext = 'mcap' if self.storage == 'mcap' else 'db3'
        final = f'{name}_{len(self._segments)}.{ext}'
        src = os.path.join(self._segment_folder, meta['relative_file_paths'][0])
        os.replace(src, os.path.join(self.path, final))
        shutil.rmtree(self._segment_folder, ignore_errors=True)
        meta['relative_file_paths'] = [final]
        for entry in meta.get('files') or []:
            entry['path'] = final
        self._segments.append(meta)
        self._write_metadata()

    def _write_metadata(self):
        segs = [s for s in self._segments if s['message_count'] > 0] or self._segments[:1]
        first = dict(segs[0])
        starts = [s['starting_time']['nanoseconds_since_epoch'] for s in segs]
        ends = [a + s['duration']['nanoseconds'] for a, s in zip(starts, segs)]
        topics = {}
        for s in segs:
            for t in s['topics_with_message_count']:
                name = t['topic_metadata']['name']
                if name in topics:
                    topics[name]['message_count'] += t['message_count']
                else:
                    topics[name] = {'message_count': t['message_count'],
                                    'topic_metadata': t['topic_metadata']}
        first.update(
            relative_file_paths=[p for s in segs for p in s['relative_file_paths']],
            files=[f for s in segs for f in (s.get('files') or [])],
            message_count=sum(s['message_count'] for s in segs),
            starting_time={'nanoseconds_since_epoch': min(starts)},
            duration={'nanoseconds': max(ends) - min(starts)},
            topics_with_message_count=list(topics.values()))
        first.pop('custom_data', None)
        head = yaml.dump({'rosbag2_bagfile_information': first}, Dumper=_DUMPER,
                         sort_keys=False)
        # Read back byte for byte; only the part dumped now is parsed back: the embedded
        # tissue's lines (fixed at start, the last key of the same mapping) would hold the
        # GIL at every segment close for as long as rendering them once was made to avoid.
        write_text(os.path.join(self.path, 'metadata.yaml'), head + self._custom_yaml,
                   check=lambda _: yaml.load(head, Loader=YAML_LOADER))

    def write(self, topic, stamp_ns, data):
        """Append one serialised message logged at `stamp_ns` [ns]."""
        if self._thread is None:
            self._write_now(topic, stamp_ns, data)
        elif self._error is not None:
            raise self._error
        elif topic not in self._topics:
            raise KeyError(topic)
        elif len(self._queue) >= self._max_queue:
            self.dropped += 1
        else:
            self._queue.append((topic, int(stamp_ns), bytes(data)))

    def _write_now(self, topic, stamp_ns, data):
        with self._lock:
            self._append(topic, stamp_ns, data)

    def _append(self, topic, stamp_ns, data):
        now = time.monotonic_ns()
        if self._writer is not None and now - self._segment_started > self.segment_ns:
            self._close_segment()
        if self._writer is None:
            self._open_segment()
        self._writer.write(self._connections[topic], int(stamp_ns), bytes(data))
        self.counts[topic] += 1

    def write_message(self, topic, stamp_ns, msg):
        """Serialise a rosbags message object and append it."""
        self.write(topic, stamp_ns, self.store.serialize_cdr(msg, self._topics[topic]))

    def close(self):
        """Finish the last segment (the bag is complete after this)."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            if self._error is not None:
                raise self._error
        if self._writer is None and not self._segments:
            self._open_segment()
        self._close_segment()


def _check_file_names(path):
    """A BagError when the bag's metadata names a data file outside its folder (rosbags
    opens `relative_file_paths` and `files[].path` relative to it): a bag never chooses a
    path. Metadata that does not parse is left to rosbags' reader to report."""
    try:
        with open(os.path.join(path, 'metadata.yaml'), encoding='utf-8') as fh:
            info = yaml.load(fh, Loader=YAML_LOADER)['rosbag2_bagfile_information']
        names = list(info.get('relative_file_paths') or []) + [
            f.get('path') for f in info.get('files') or [] if isinstance(f, dict)]
    except Exception:  # any damage: the reader below names it
        return
    for name in names:
        if not (isinstance(name, str) and name and name == os.path.basename(name)
                and name not in ('.', '..') and '\\' not in name and '\0' not in name):
            raise BagError(f'{path}: metadata.yaml names the data file {shown(name)}, which '
                           'is not a file name inside the bag folder')


def _open_reader(path):
    from rosbags.rosbag2 import Reader
    if not os.path.isdir(path):
        raise BagError(f'{path}: no such bag folder')
    if not os.path.isfile(os.path.join(path, 'metadata.yaml')):
        raise BagError(f'{path}: no metadata.yaml (not a rosbag2 folder, or a recording '
                       'that never finished its first segment)')
    _check_file_names(path)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several types for damaged bags
        raise BagError(f'{path}: cannot be opened ({type(exc).__name__}: {exc})') from None
    return reader


def bag_info(path):
    """(topics {name: (type, count)}, custom_data dict) of a bag."""
    reader = _open_reader(path)
    try:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    finally:
        reader.close()
    with open(os.path.join(path, 'metadata.yaml')) as fh:
        info = yaml.load(fh, Loader=YAML_LOADER).get('rosbag2_bagfile_information', {})
    custom = info.get('custom_data') or {}
    if not isinstance(custom, dict):
        raise BagError(f'{path}: metadata custom_data must be a mapping, got {shown(custom)}')
    return topics, dict(custom)


def read_topic(path, topic):
    """All messages of `topic`: list of (log time [ns], deserialised message)."""
    ts = typestore()
    reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f'{path}: has no topic {topic!r} '
                           f'(topics: {sorted({c.topic for c in reader.connections})})')
        return [(t, ts.deserialize_cdr(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=conns)]
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f'{path}: cannot be read ({type(exc).__name__}: {exc})') from None
    finally:
        reader.close()


def read_poses(path, topic='stylus/pose'):
    """Recorded poses as arrays: (log_ns (K,), stamp_ns (K,), position (K, 3) [m])."""
    msgs = read_topic(path, topic)
    log = np.array([t for t, _ in msgs], dtype=np.int64)
    stamp = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                      for _, m in msgs], dtype=np.int64)
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, m in msgs], dtype=np.float64).reshape(-1, 3)
    return log, stamp, pos


def read_frames(path, topic='haptic/frame'):
    """HapticFrames as arrays: dict of stamp_ns, stylus (K, 3), force (K, 3), contact, ...,
    and log_ns (when each was written: the order the simulation stepped them in)."""
    logged = read_topic(path, topic)
    msgs = [m for _, m in logged]
    return {
        'log_ns': np.array([t for t, _ in logged], dtype=np.int64),
        'stamp_ns': np.array([m.stamp.sec * 1_000_000_000 + m.stamp.nanosec for m in msgs],
                             dtype=np.int64),
        'stylus': np.array([[m.stylus.x, m.stylus.y, m.stylus.z] for m in msgs]).reshape(-1, 3),
        'force': np.array([[m.force.x, m.force.y, m.force.z] for m in msgs]).reshape(-1, 3),
        'contact': np.array([m.contact_node for m in msgs], dtype=np.int64),
        'depth': np.array([m.depth for m in msgs]),
        'rings': np.array([m.rings for m in msgs], dtype=np.int64),
        'kh_area': np.array([m.kh_area for m in msgs]),
        'km_area': np.array([m.km_area for m in msgs]),
        'energy': np.array([m.energy for m in msgs]),
        'step_us': np.array([m.step_time_us for m in msgs]),
    }
