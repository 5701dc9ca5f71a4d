"""The workspace's messages (hapticsub_interfaces) as a ROS install meets them: the bytes the
1 kHz paths write and read by hand against the generated classes' serialisation, field by
field; each message over DDS between two processes with the generated type support; and a
demo's bag decoded from the definitions stored in it alone, with rosidl's type hashes."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rclpy.serialization import deserialize_message, serialize_message

from hapticsub_interfaces.msg import HapticFrame, LocalForceModel, SubdivisionEvent
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.local_model import FIELDS, KIND_NONE, KIND_PLANE, LocalForceModel as \
    Model
from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.nodes.convert import LocalModelBytes
from hapticsub_ros.recording.bags import pack_haptic_frame, typestore
from ros_helpers import ROOT, wait_for

FRAMES = ['', 'a', 'ab', 'abc', 'base', 'stylus_base', 'left/stylus_base', 'x' * 13, 'é/ü']
MS = 1_000_000


def model_values(seed, kind=KIND_PLANE):
    """FIELDS values of a plausible model (a unit normal, k >= 0), all digits significant."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    return [float(rng.integers(0, 2**31)), float(rng.integers(0, 10**9)),
            *rng.normal(size=3) * 0.05, *rng.normal(size=3) * 2.0, *rng.normal(size=3) * 0.05,
            *n, float(rng.uniform(0, 500)), float(kind)]


def generated(values, valid_for_s, frame):
    """The generated class filled from FIELDS values, field by field by name."""
    m = LocalForceModel()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = int(values[0]), int(values[1])
    m.kind = int(values[15])
    m.valid_for.sec, m.valid_for.nanosec = divmod(round(valid_for_s * 1e9), 10**9)
    for vec, k in ((m.position, 2), (m.force, 5), (m.anchor, 8), (m.normal, 11)):
        vec.x, vec.y, vec.z = values[k:k + 3]
    m.stiffness = values[14]
    return m


def fields_of(m):
    """FIELDS values and the validity [s] of a generated LocalForceModel, by name."""
    return [float(m.header.stamp.sec), float(m.header.stamp.nanosec),
            m.position.x, m.position.y, m.position.z, m.force.x, m.force.y, m.force.z,
            m.anchor.x, m.anchor.y, m.anchor.z, m.normal.x, m.normal.y, m.normal.z,
            m.stiffness, float(m.kind)], m.valid_for.sec + m.valid_for.nanosec * 1e-9


def cdr_padding(frame):
    """Byte positions of LocalForceModel's alignment padding in plain CDR, from the rules
    (each primitive aligned to its size, counted from the end of the 4-byte encapsulation
    header), and the message's length: written out here, apart from nodes/convert.py."""
    pos = 4 + 4 + 4 + 4 + len(frame.encode()) + 1 + 1   # stamp, length, string + NUL, kind
    gaps = []
    for size, count in ((4, 2), (8, 13)):               # valid_for's int32/uint32, 13 float64
        start = pos
        pos += (-(pos - 4)) % size
        gaps += range(start, pos)
        pos += size * count
    return gaps, pos


@pytest.mark.parametrize('frame', FRAMES)
def test_the_simulations_model_bytes_are_the_generated_serialisation(frame):
    """What the simulation publishes (LocalModelBytes.render) is what rclpy serialises from
    the generated class with the same values: every byte outside CDR's alignment padding,
    which the render zeroes (rclpy leaves whatever was in its buffer there), and every
    field by name once deserialised. rosbags' serialiser, a third implementation, writes
    exactly the rendered bytes."""
    out = LocalModelBytes(frame)
    store = typestore()
    for seed, kind, valid in ((1, KIND_PLANE, 0.0), (2, KIND_NONE, 0.0125), (3, KIND_PLANE, 2.5)):
        values = model_values(seed, kind)
        rendered = out.render(values, valid)
        expected = serialize_message(generated(values, valid, frame))
        gaps, size = cdr_padding(frame)
        assert len(rendered) == len(expected) == size
        differ = [k for k in range(size) if rendered[k] != expected[k]]
        assert set(differ) <= set(gaps), (differ, gaps)
        assert all(rendered[k] == 0 for k in gaps)
        back = deserialize_message(rendered, LocalForceModel)
        assert back.header.frame_id == frame
        got, got_valid = fields_of(back)
        assert dict(zip(FIELDS, got)) == dict(zip(FIELDS, values))
        assert got_valid == pytest.approx(valid, abs=1e-9)
        msg = store.deserialize_cdr(rendered, 'hapticsub_interfaces/msg/LocalForceModel')
        assert bytes(store.serialize_cdr(msg, 'hapticsub_interfaces/msg/LocalForceModel')) == \
            rendered


def test_the_simulations_1khz_render_of_a_model_object_is_the_same_bytes():
    """render_model(m), which the pose callback uses, is render(m.to_list(), valid_for)."""
    out = LocalModelBytes('left/stylus_base')
    for seed, kind, valid in ((9, KIND_PLANE, 0.0), (10, KIND_NONE, 0.03)):
        m = Model.from_list(model_values(seed, kind), valid_for_s=valid)
        assert out.render_model(m) == out.render(m.to_list(), valid)
        got, got_valid = LocalModelBytes.parse(out.render_model(m))
        assert got == m.to_list() and got_valid == pytest.approx(valid, abs=1e-9)


@pytest.mark.parametrize('frame', FRAMES)
def test_the_driver_reads_what_the_generated_class_serialises(frame):
    """What the driver takes from the wire (LocalModelBytes.parse) is, field by field, what
    rclpy serialised from the generated class, little or big endian (rosbags writes the
    big-endian CDR that a peer on such a machine would send)."""
    store = typestore()
    for seed, kind, valid in ((4, KIND_PLANE, 0.0), (5, KIND_NONE, 0.25)):
        values = model_values(seed, kind)
        msg = generated(values, valid, frame)
        got, got_valid = LocalModelBytes.parse(serialize_message(msg))
        assert dict(zip(FIELDS, got)) == dict(zip(FIELDS, values))
        assert got_valid == pytest.approx(valid, abs=1e-9)
        le = store.deserialize_cdr(serialize_message(msg),
                                   'hapticsub_interfaces/msg/LocalForceModel')
        be = bytes(store.serialize_cdr(le, 'hapticsub_interfaces/msg/LocalForceModel',
                                       little_endian=False))
        assert be[:2] == b'\x00\x00'
        got, got_valid = LocalModelBytes.parse(be)
        assert dict(zip(FIELDS, got)) == dict(zip(FIELDS, values))
        assert got_valid == pytest.approx(valid, abs=1e-9)


def test_truncated_or_foreign_bytes_are_refused_never_raise():
    raw = LocalModelBytes().render(model_values(6), 0.0)
    for cut in range(len(raw)):
        assert LocalModelBytes.parse(raw[:cut]) is None, cut
    wrench = serialize_message(generated(model_values(6), 0.0, 'f').header)
    assert LocalModelBytes.parse(wrench) is None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_any_bytes_parse_or_are_refused(data):
    out = LocalModelBytes.parse(data)
    assert out is None or (len(out[0]) == len(FIELDS) and isinstance(out[1], float))


def test_a_kind_the_driver_does_not_know_is_dropped():
    """A kind other than KIND_NONE / KIND_PLANE (a newer simulation's) is refused by name:
    the driver drops and counts it, and the force ramps out as when models stop."""
    values, _ = LocalModelBytes.parse(LocalModelBytes().render(model_values(7, kind=7)))
    with pytest.raises(InputError, match='kind 7'):
        Model.from_list(values)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(InputError, match='valid_for'):
            Model.from_list(model_values(7), valid_for_s=bad)
    assert not Model.from_list(model_values(7, KIND_NONE)).active


def test_a_models_validity_window_shortens_the_drivers_timeout():
    """valid_for 10 ms under a 50 ms timeout: the force ramps out from 10 ms on (the first
    lower force a tick after the first stale one); 0 keeps the timeout; a window longer
    than the timeout does not lengthen it."""
    def ramp_start(valid_for_s):
        cmd = ForceCommand(timeout_s=0.05, ramp_s=0.1, max_rate=1e9)
        cmd.update(0)
        cmd.set_target([0.0, 0.0, 2.0])
        cmd.fresh(0, valid_for_s)
        return next(k for k in range(1, 500) if np.linalg.norm(cmd.update(k * MS)) < 2.0)
    assert ramp_start(0.01) == 12
    assert ramp_start(0.0) == ramp_start(0.2) == 52


def test_haptic_frame_bytes_are_the_generated_serialisation():
    """The bags' hand-packed HapticFrame (recording/bags.py) against rclpy's serialisation of
    the generated class: equal outside the two 4-byte alignment gaps (after the int32
    contact_node and rings), and field by field."""
    packed = pack_haptic_frame(12, 345, (0.1, -0.2, 0.3), (1.0, 2.0, 3.0), -1, 0.004, 2, 55.0,
                               44.0, 12.5, 1e-3)
    m = HapticFrame(contact_node=-1, depth=0.004, rings=2, kh_area=55.0, km_area=44.0,
                    step_time_us=12.5, energy=1e-3)
    m.stamp.sec, m.stamp.nanosec = 12, 345
    m.stylus.x, m.stylus.y, m.stylus.z = 0.1, -0.2, 0.3
    m.force.x, m.force.y, m.force.z = 1.0, 2.0, 3.0
    expected = serialize_message(m)
    gaps = set(range(64, 68)) | set(range(80, 84))
    assert len(packed) == len(expected) == 116
    assert {k for k in range(116) if packed[k] != expected[k]} <= gaps
    assert deserialize_message(packed, HapticFrame) == m


def _peer_messages():
    frame = HapticFrame(contact_node=7, depth=0.0125, rings=2, kh_area=61.5, km_area=58.25,
                        step_time_us=17.5, energy=2.5e-4)
    frame.stamp.sec, frame.stamp.nanosec = 10, 11
    frame.stylus.x, frame.force.z = 0.01, 1.75
    model = generated(model_values(8), 0.02, 'left/stylus_base')
    model.header.stamp.sec = 20
    event = SubdivisionEvent(event='subdivide', contact_node=3, n_nodes=613, step=2**40 + 5)
    event.stamp.sec = 30
    return [frame, model, event]


@pytest.mark.dds
def test_each_message_crosses_dds_between_two_processes(ros_context):
    """The test publishes each message typed; a second process (test/interfaces_peer.py)
    receives it with the generated type support and publishes it back, marked; the test
    receives that and compares every field."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    peer = subprocess.Popen([sys.executable, os.path.join(ROOT, 'test', 'interfaces_peer.py')],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    node = rclpy.create_node('interfaces_test', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    sent = _peer_messages()
    got, pubs = {}, []
    for msg in sent:
        name = type(msg).__name__
        pubs.append(node.create_publisher(type(msg), f'peer_in/{name}', qos))
        node.create_subscription(type(msg), f'peer_out/{name}',
                                 lambda m, n=name: got.setdefault(n, m), qos)
    try:
        assert peer.stdout.readline().strip() == 'ready', peer.stderr.read()[-3000:]

        def all_back():
            for pub, msg in zip(pubs, sent):
                if type(msg).__name__ not in got:
                    pub.publish(msg)
            return len(got) == len(sent)
        assert wait_for(all_back, timeout_s=60.0,
                        spin=lambda: executor.spin_once(timeout_sec=0.05)), sorted(got)
    finally:
        peer.stdin.close()
        peer.wait(30)
        executor.shutdown()
        node.destroy_node()
    frame, model, event = sent
    frame.stamp.sec += 1
    model.header.stamp.sec += 1
    model.header.frame_id += '/echoed'
    event.stamp.sec += 1
    event.event += '/echoed'
    for msg in sent:
        assert got[type(msg).__name__] == msg
    assert peer.returncode == 0


def _rosidl_hash(msgtype):
    """The RIHS01 hash rosidl computed for a type at build time: its share/<pkg>/msg/*.json
    under the ament prefixes, else the venv (where the set-up built the interfaces)."""
    package, _, name = msgtype.split('/')
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':') if p]
    path = next(f for f in (os.path.join(p, 'share', package, 'msg', f'{name}.json')
                            for p in [*prefixes, sys.prefix]) if os.path.isfile(f))
    with open(path) as fh:
        hashes = json.load(fh)['type_hashes']
    return next(h['hash_string'] for h in hashes if h['type_name'] == msgtype)


@pytest.mark.dds
@pytest.mark.slow
def test_a_demo_bag_decodes_from_its_own_definitions_with_rosidls_hashes(demo_run):
    """What `ros2 bag play` and Foxglove need: every connection of the demo's bag names its
    type, carries the full definition (dependencies included) and the RIHS01 hash that
    rosidl computes for the generated type; a typestore that knows only what the bag holds
    decodes every message of every topic."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    result, out = demo_run
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    store = get_typestore(Stores.EMPTY)       # builtin_interfaces only: not the package's files
    decoded = {}
    with Reader(out / 'session') as reader:
        for c in reader.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert {'stylus/pose', 'tissue/wrench', 'tissue/local_force_model'} <= set(topics)
        assert topics['tissue/local_force_model'] == 'hapticsub_interfaces/msg/LocalForceModel'
        for c in reader.connections:
            assert c.digest == _rosidl_hash(c.msgtype) == store.hash_rihs01(c.msgtype), c.topic
        for c, _t, raw in reader.messages():
            decoded.setdefault(c.topic, []).append(store.deserialize_cdr(raw, c.msgtype))
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert {t: len(m) for t, m in decoded.items()} == {t: n for t, n in counts.items() if n}
    models = decoded['tissue/local_force_model']
    assert {m.kind for m in models} <= {KIND_NONE, KIND_PLANE} and \
        any(m.kind == KIND_PLANE for m in models)
    assert all(abs(math.hypot(m.normal.x, m.normal.y, m.normal.z) - 1) < 1e-6 for m in models)
