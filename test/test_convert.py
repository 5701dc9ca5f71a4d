"""The shell's message conversions: serialised stamped messages built and read by hand."""
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message

from hapticsub_ros.nodes import convert


def test_rendered_bytes_are_the_messages_rclpy_would_send():
    wrench = convert.wrench_bytes().render(12, 345, 0.1, -0.2, 1.5)
    m = WrenchStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 345
    m.header.frame_id = convert.FRAME
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = 0.1, -0.2, 1.5
    assert wrench == serialize_message(m)
    pose = convert.pose_bytes().render(7, 8, 0.01, 0.02, -0.03, 0.0, 0.0, 0.6, 0.8)
    back = deserialize_message(pose, PoseStamped)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (7, 8)
    assert back.header.frame_id == convert.FRAME
    p, q = back.pose.position, back.pose.orientation
    assert (p.x, p.y, p.z, q.x, q.y, q.z, q.w) == (0.01, 0.02, -0.03, 0.0, 0.0, 0.6, 0.8)


@pytest.mark.parametrize('frame', ['', 'a', 'map', 'base', 'stylus_base', 'x' * 13, 'é/ü'])
def test_parsed_header_and_floats_match_rclpy_for_any_frame(frame):
    m = PoseStamped()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = -3, 999_999_999
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 1.25, float('nan'), -3e-9
    sec, nanosec, xyz = convert.parse_stamped(serialize_message(m), 3)
    assert (sec, nanosec) == (-3, 999_999_999)
    assert xyz[0] == 1.25 and np.isnan(xyz[1]) and xyz[2] == -3e-9


def test_big_endian_cdr_is_read_too():
    body = struct.pack('>iII', 5, 6, 2) + b'a\x00' + b'\x00' * 2 + struct.pack('>3d', 1, 2, 3)
    assert convert.parse_stamped(b'\x00\x00\x00\x00' + body, 3) == (5, 6, (1.0, 2.0, 3.0))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_any_bytes_parse_or_are_refused_never_raise(data):
    out = convert.parse_stamped(data, 3)
    assert out is None or (len(out) == 3 and len(out[2]) == 3)


def test_truncated_messages_are_refused():
    template = convert.wrench_bytes()
    raw = template.render(1, 2, 3.0, 4.0, 5.0)
    for cut in range(template.offset + 24):  # short of the force's three float64
        assert convert.parse_stamped(raw[:cut], 3) is None
    assert convert.parse_stamped(raw[:template.offset + 24], 3) == (1, 2, (3.0, 4.0, 5.0))


def test_read_pose_and_wrench_take_plain_cdr_and_refuse_what_is_no_message():
    pose = convert.pose_bytes().render(3, 4, 0.5, -0.5, 0.25, 0.0, 0.0, 0.0, 1.0)
    assert convert.read_pose(pose) == (3, 4, (0.5, -0.5, 0.25))
    wrench = convert.wrench_bytes().render(5, 6, 1.0, 2.0, 3.0)
    assert convert.read_wrench(wrench) == (5, 6, (1.0, 2.0, 3.0))
    for junk in (b'', b'\x00\x07' + bytes(range(40)), b'\x00\x01\x00\x00\xff\xff'):
        assert convert.read_pose(junk) is None and convert.read_wrench(junk) is None
