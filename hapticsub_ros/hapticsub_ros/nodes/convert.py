"""Message <-> array conversions (the only place that knows both)."""
import struct

import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from std_msgs.msg import ColorRGBA
from geometry_msgs.msg import Point

from hapticsub_ros.core.local_model import duration, message_values

FRAME = 'stylus_base'


def frame_id(namespace, base_frame=FRAME):
    """The frame id of a node's messages: `base_frame` under the node's namespace
    (`/left` -> `left/stylus_base`), so two namespaced devices never share a frame. tf2
    frame ids carry no leading slash (REP 105 naming)."""
    ns = namespace.strip('/')
    return f'{ns}/{base_frame}' if ns else base_frame
LEVEL_COLOURS = [(0.75, 0.75, 0.75, 1.0), (0.9, 0.35, 0.2, 1.0), (0.2, 0.5, 0.9, 1.0)]


class StampedBytes:
    """A stamped message kept serialised (CDR): each render rewrites the stamp and a run of
    float64 fields in place. rclpy publishes bytes as they are: 1.5 us a publish against
    7.5 us for a message object, on both ends of the 1 kHz loop.

    `msg` is a filled message whose `count` float64 fields to rewrite hold, in order, the
    first `count` SENTINELS: found in its serialisation, they locate the run.
    """

    SENTINELS = (1234.5678125, -8765.4321875, 3141.5926, -2718.2818, 1414.2135, -1732.0508,
                 2236.0679)

    def __init__(self, msg, count):
        from rclpy.serialization import serialize_message
        raw = bytearray(serialize_message(msg))
        if raw[0:2] != b'\x00\x01':
            raise RuntimeError('unexpected serialisation (need little-endian CDR)')
        self.offset = raw.find(struct.pack(f'<{count}d', *self.SENTINELS[:count]))
        if self.offset < 0:
            raise RuntimeError('sentinel values not found in the serialised message')
        self.template = raw
        self._pack = struct.Struct(f'<{count}d').pack_into

    def render(self, sec, nanosec, *values):
        out = bytearray(self.template)
        _STAMP.pack_into(out, 4, sec, nanosec)
        self._pack(out, self.offset, *values)
        return bytes(out)


_STAMP = struct.Struct('<iI')


def wrench_bytes(frame=FRAME):
    """StampedBytes of a WrenchStamped: render(sec, nanosec, fx, fy, fz) (torque zero)."""
    m = WrenchStamped()
    m.header.frame_id = frame
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = StampedBytes.SENTINELS[:3]
    return StampedBytes(m, 3)


def pose_bytes(frame=FRAME):
    """StampedBytes of a PoseStamped: render(sec, nanosec, x, y, z, qx, qy, qz, qw)."""
    m = PoseStamped()
    m.header.frame_id = frame
    p, q = m.pose.position, m.pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = StampedBytes.SENTINELS
    return StampedBytes(m, 7)


def parse_stamped(data, count):
    """(sec, nanosec, first `count` float64 after the header) of a serialised message that
    is a std_msgs/Header followed by float64 fields (PoseStamped, WrenchStamped); None when
    the bytes are not plain CDR of that shape (the caller then deserialises them fully)."""
    if len(data) < 16 or data[0] != 0 or data[1] > 1:
        return None
    end = '<' if data[1] == 1 else '>'
    sec, nanosec, length = struct.unpack_from(end + 'iII', data, 4)
    start = 16 + length
    start += (-(start - 4)) % 8  # float64 aligned to 8 from the start of the body
    if length == 0 or start + 8 * count > len(data):
        return None
    return sec, nanosec, struct.unpack_from(f'{end}{count}d', data, start)


def _read(data, msg_type, floats):
    """parse_stamped(data, 3), else rclpy's full deserialiser; None when the bytes are no
    `msg_type` at all (a broken peer: the caller drops and counts them)."""
    parsed = parse_stamped(data, 3)
    if parsed is not None:
        return parsed
    from rclpy.serialization import deserialize_message
    try:
        msg = deserialize_message(data, msg_type)
    except Exception:  # rclpy raises several types for malformed bytes
        return None
    return msg.header.stamp.sec, msg.header.stamp.nanosec, floats(msg)


def read_pose(data):
    """(sec, nanosec, (x, y, z)) of serialised PoseStamped bytes, or None if malformed."""
    return _read(data, PoseStamped, lambda m: (m.pose.position.x, m.pose.position.y,
                                               m.pose.position.z))


def read_wrench(data):
    """(sec, nanosec, (fx, fy, fz)) of serialised WrenchStamped bytes, or None if
    malformed."""
    return _read(data, WrenchStamped, lambda m: (m.wrench.force.x, m.wrench.force.y,
                                                 m.wrench.force.z))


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


def _model_layout(string_bytes):
    """Byte offsets (kind, valid_for, the 13 float64) of a LocalForceModel whose frame id
    takes `string_bytes` (its NUL included), by CDR's rules: the body starts after the
    4-byte encapsulation header, and each field is aligned to its size from there."""
    def aligned(offset, size):
        return offset + (-(offset - 4)) % size
    kind = 16 + string_bytes                  # header: stamp (8), length (4), the string
    valid_for = aligned(kind + 1, 4)          # builtin_interfaces/Duration: int32, uint32
    floats = aligned(valid_for + 8, 8)
    return kind, valid_for, floats, floats + 8 * 13


class LocalModelBytes:
    """tissue/local_force_model (hapticsub_interfaces/msg/LocalForceModel) kept serialised
    both ways, from and to core/local_model.FIELDS values: a render packs the whole message
    in one struct, a parse reads the fields where CDR puts them (`_model_layout`, checked at
    construction against rclpy's own serialisation of a probe, every byte but the padding);
    other encodings go through rclpy's deserialiser. Padding bytes are zero here; rclpy
    leaves them as they were in memory.

    The 13 float64 after `valid_for` are FIELDS[2:15] in order: position, force, anchor,
    normal, stiffness; `kind` is FIELDS' `active`.
    """

    def __init__(self, frame=FRAME):
        from rclpy.serialization import serialize_message
        from hapticsub_interfaces.msg import LocalForceModel
        msg = LocalForceModel(kind=0x5A, stiffness=StampedBytes.SENTINELS[6])
        msg.header.frame_id = frame
        msg.valid_for.sec, msg.valid_for.nanosec = 0x123, 0x2345678   # 291.036984440 s
        for i, vec in enumerate((msg.position, msg.force, msg.anchor, msg.normal)):
            vec.x, vec.y, vec.z = (1e300 / (3 * i + k + 7.0) for k in range(3))
        raw = bytearray(serialize_message(msg))
        text = frame.encode()
        kind, valid_for, floats, end = _model_layout(len(text) + 1)
        # The whole message in one pack: encapsulation, stamp, the frame (length, bytes,
        # NUL), kind, padding, valid_for, padding, 13 float64.
        self._all = struct.Struct(f'<4siII{len(text) + 1}sB{valid_for - kind - 1}xiI'
                                  f'{floats - valid_for - 8}x13d')
        self._pack = self._all.pack
        self._cdr, self._length, self._text = bytes(raw[0:4]), len(text) + 1, text + b'\x00'
        probe = self.render([0, 0, *struct.unpack_from('<13d', raw, floats), 0x5A],
                            0x123 + 0x2345678 * 1e-9)
        padding = set(range(kind + 1, valid_for)) | set(range(valid_for + 8, floats))
        if raw[0:2] != b'\x00\x01' or len(raw) != end or len(probe) != end or any(
                probe[k] != raw[k] for k in range(end) if k not in padding):
            raise RuntimeError('unexpected LocalForceModel serialisation')

    def render(self, values, valid_for_s=0.0):
        """Serialised LocalForceModel of FIELDS `values`, valid `valid_for_s` [s]."""
        sec, nanosec, px, py, pz, fx, fy, fz, sx, sy, sz, nx, ny, nz, k, kind = values
        vs, vn = duration(valid_for_s)
        return self._pack(self._cdr, int(sec), int(nanosec), self._length, self._text,
                          int(kind), vs, vn, px, py, pz, fx, fy, fz, sx, sy, sz, nx, ny, nz, k)

    def render_model(self, m):
        """Serialised LocalForceModel of a core/local_model.LocalForceModel `m` (the same
        bytes as `render(m.to_list(), m.valid_for_s)`, without the list: the 1 kHz path)."""
        sec, nanosec = divmod(m.stamp_ns, 1_000_000_000)
        vs, vn = duration(m.valid_for_s)
        (px, py, pz), (fx, fy, fz), (sx, sy, sz), (nx, ny, nz) = m.p, m.force, m.s, m.n
        return self._pack(self._cdr, sec, nanosec, self._length, self._text,
                          m.kind, vs, vn, px, py, pz, fx, fy, fz, sx, sy, sz,
                          nx, ny, nz, m.stiffness)

    @staticmethod
    def parse(data):
        """(FIELDS values, valid_for [s]) of received bytes; None when they are no
        LocalForceModel (a broken peer: the caller drops and counts them). The values
        themselves are checked by LocalForceModel.from_list
        (core/local_model.py)."""
        if len(data) >= 16 and data[0] == 0 and data[1] <= 1:   # plain CDR, either order
            end = '<' if data[1] == 1 else '>'
            sec, nanosec, length = struct.unpack_from(end + 'iII', data, 4)
            kind, valid_for, floats, size = _model_layout(length)
            if length > 0 and size == len(data):
                vs, vn = struct.unpack_from(end + 'iI', data, valid_for)
                return [float(sec), float(nanosec),
                        *struct.unpack_from(f'{end}13d', data, floats),
                        float(data[kind])], vs + vn * 1e-9
        from rclpy.serialization import deserialize_message
        from hapticsub_interfaces.msg import LocalForceModel
        try:
            return message_values(deserialize_message(data, LocalForceModel))
        except Exception:  # noqa: BLE001 - rclpy raises several types for malformed bytes
            return None
