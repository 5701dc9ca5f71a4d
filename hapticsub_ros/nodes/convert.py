"""Message <-> array conversions (the only place that knows both)."""
import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from std_msgs.msg import ColorRGBA
from geometry_msgs.msg import Point

FRAME = 'stylus_base'
LEVEL_COLOURS = [(0.75, 0.75, 0.75, 1.0), (0.9, 0.35, 0.2, 1.0), (0.2, 0.5, 0.9, 1.0)]


def stamp_ns(stamp):
    """builtin_interfaces/Time -> ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def pose_to_position(msg):
    """PoseStamped -> (3,) tip position [m]."""
    p = msg.pose.position
    return np.array([p.x, p.y, p.z], dtype=np.float64)


class PoseOut:
    """One reusable PoseStamped (a publish serialises it, so refilling is safe): building a
    new message per sample cost about 10 us of the 1 ms budget."""

    def __init__(self, frame=FRAME):
        self.msg = PoseStamped()
        self.msg.header.frame_id = frame
        self.msg.pose.orientation.w = 1.0

    def fill(self, position, orientation, stamp):
        m = self.msg
        m.header.stamp = stamp
        p = m.pose.position
        p.x, p.y, p.z = float(position[0]), float(position[1]), float(position[2])
        q = m.pose.orientation
        q.x, q.y, q.z, q.w = (float(orientation[0]), float(orientation[1]),
                              float(orientation[2]), float(orientation[3]))
        return m


class WrenchOut:
    """One reusable WrenchStamped (torque stays zero: 3-DOF output)."""

    def __init__(self, frame=FRAME):
        self.msg = WrenchStamped()
        self.msg.header.frame_id = frame

    def fill(self, force, stamp):
        m = self.msg
        m.header.stamp = stamp
        f = m.wrench.force
        f.x, f.y, f.z = float(force[0]), float(force[1]), float(force[2])
        return m


def wrench_to_force(msg):
    """WrenchStamped -> (3,) force [N]."""
    f = msg.wrench.force
    return np.array([f.x, f.y, f.z], dtype=np.float64)


def fill_marker(marker, positions, triangles, node_level):
    """Fill a TRIANGLE_LIST Marker: one vertex triple per triangle, coloured by level."""
    corners = positions[triangles.ravel()]
    levels = node_level[triangles].max(axis=1).repeat(3)
    marker.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in corners]
    palette = [ColorRGBA(r=r, g=g, b=b, a=a) for r, g, b, a in LEVEL_COLOURS]
    marker.colors = [palette[min(int(lv), len(palette) - 1)] for lv in levels]
    return marker


class MarkerBytes:
    """A TRIANGLE_LIST Marker kept serialised: each publish rewrites only the corner points
    and the stamp in place (1.8 ms of Python objects per message become about 20 us).

    Built once per mesh configuration (the triangle count and the colours are fixed there).
    """

    SENTINEL = 1234.5678125

    def __init__(self, triangles, node_level, *, frame=FRAME):
        from rclpy.serialization import serialize_message
        from visualization_msgs.msg import Marker

        self.triangles = np.asarray(triangles).ravel()
        marker = Marker(type=Marker.TRIANGLE_LIST, action=Marker.ADD, ns='tissue', id=0)
        marker.header.frame_id = frame
        marker.pose.orientation.w = 1.0
        marker.scale.x = marker.scale.y = marker.scale.z = 1.0
        corners = np.full((len(self.triangles), 3), self.SENTINEL)
        fill_marker(marker, corners.reshape(-1, 3), np.arange(len(self.triangles)).reshape(-1, 3),
                    np.asarray(node_level)[self.triangles])
        raw = bytearray(serialize_message(marker))
        pattern = corners.tobytes()
        self.offset = raw.find(pattern)
        if self.offset < 0 or raw[0:2] != b'\x00\x01':
            raise RuntimeError('unexpected Marker serialisation (need little-endian CDR)')
        self.template = raw
        self.size = len(pattern)

    def render(self, positions, stamp):
        """Serialised Marker with the corners of `positions` (N, 3) [m] and `stamp`."""
        out = bytearray(self.template)
        out[4:12] = np.array([stamp.sec, stamp.nanosec], dtype='<u4').tobytes()
        corners = np.ascontiguousarray(positions[self.triangles], dtype='<f8')
        out[self.offset:self.offset + self.size] = corners.tobytes()
        return bytes(out)


def status(name, hardware_id, values, *, level=0, message='ok'):
    """A DiagnosticStatus with key/value strings."""
    st = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                          hardware_id=hardware_id)
    st.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                 for k, v in values.items()]
    return st
