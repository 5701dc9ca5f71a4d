"""rosbag2 recording and replay through rosbags (no rosbag2 wheel exists).

Bags are written as mcap (default) or sqlite3. Messages arrive already CDR-serialised (from
rclpy's raw subscriptions, or serialised here with rosbags' typestore, byte-identical to
rclpy's), so recording never deserialises on the hot path.
"""
import os

import numpy as np

STORAGES = ('mcap', 'sqlite3')


class BagError(RuntimeError):
    """A bag that cannot be read or written; the message names the bag."""


def typestore():
    """The Jazzy typestore of rosbags."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


class BagRecorder:
    """Writes CDR messages of a few topics into a new rosbag2 folder.

    Parameters
    ----------
    path : str
        Bag folder to create (must not exist).
    storage : str
        'mcap' or 'sqlite3'.
    """

    def __init__(self, path, *, storage='mcap'):
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGES:
            raise BagError(f'{path}: storage must be one of {STORAGES}, got {storage!r}')
        if os.path.exists(path):
            raise BagError(f'{path}: already exists (a bag is never overwritten)')
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.path = path
        self._ts = typestore()
        self._writer = Writer(path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._connections = {}
        self.counts = {}

    def add_topic(self, topic, msgtype):
        """Declare `topic` with ROS type `msgtype` ('geometry_msgs/msg/PoseStamped')."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=self._ts)
            self.counts[topic] = 0

    def write(self, topic, stamp_ns, data):
        """Append one serialised message received at `stamp_ns` [ns]."""
        self._writer.write(self._connections[topic], int(stamp_ns), bytes(data))
        self.counts[topic] += 1

    def write_message(self, topic, stamp_ns, msg):
        """Serialise a rosbags message object and append it."""
        conn = self._connections[topic]
        self.write(topic, stamp_ns, self._ts.serialize_cdr(msg, conn.msgtype))

    def close(self):
        """Finish the bag (writes metadata.yaml)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def read_topic(path, topic):
    """All messages of `topic`: list of (log time [ns], deserialised message)."""
    from rosbags.rosbag2 import Reader
    if not os.path.isdir(path):
        raise BagError(f'{path}: no such bag folder')
    ts = typestore()
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                raise BagError(f'{path}: has no topic {topic!r} '
                               f'(topics: {sorted({c.topic for c in reader.connections})})')
            return [(t, ts.deserialize_cdr(raw, c.msgtype))
                    for c, t, raw in reader.messages(connections=conns)]
    except BagError:
        raise
    except Exception as exc:  # rosbags raises several types for damaged files
        raise BagError(f'{path}: cannot be read ({type(exc).__name__}: {exc})') from None


def read_poses(path, topic='stylus/pose'):
    """Recorded poses as arrays: (log_ns (K,), stamp_ns (K,), position (K, 3) [m])."""
    msgs = read_topic(path, topic)
    log = np.array([t for t, _ in msgs], dtype=np.int64)
    stamp = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                      for _, m in msgs], dtype=np.int64)
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, m in msgs], dtype=np.float64).reshape(-1, 3)
    return log, stamp, pos
