"""The typed interfaces in the 1 kHz paths: the simulation node's pose callback with the force
model as hapticsub_interfaces/msg/LocalForceModel bytes against the std_msgs/Float64MultiArray
bytes it sent before, and the conversions on their own.

Run:  .venv/bin/python benchmarks/bench_interfaces.py [--cycles 20] [--out docs/benchmarks/interfaces.md]

One process, one run: a Simulation node (default scene) is built in process and its
`on_pose` is called with serialised poses of a press cycle (0 to 15 mm and back, 400
steps), the variants taking turns cycle by cycle so that a drift of the shared machine's load
falls on all alike:
- `typed bytes` (the node as it is): the model object rendered by
  convert.LocalModelBytes.render_model and published raw on a LocalForceModel publisher;
- `old bytes` (before): the model's FIELDS list rendered as the std_msgs/Float64MultiArray
  bytes the model was sent as before the typed message (`_OldBytes` here), raw on a
  Float64MultiArray publisher;
- `typed objects`: a generated LocalForceModel filled field by field and handed to rclpy,
  which serialises it (what a node without the byte templates would do).
A subscription of each model topic in a second node of the process makes every publish
send its packet. Private ROS_DOMAIN_ID, localhost discovery.
"""
import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from benchmarks.common import emit, machine  # noqa: E402

CYCLE = 400          # steps of one press cycle
DEPTH = 0.015        # [m], x/L = 0.5 on the default scene


def _typed_objects(frame):
    """A render that builds the generated message (the typed-objects variant)."""
    from hapticsub_interfaces.msg import LocalForceModel

    def render(values, valid_for_s=0.0):
        m = LocalForceModel()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = int(values[0]), int(values[1])
        m.kind = int(values[15])
        for vec, k in ((m.position, 2), (m.force, 5), (m.anchor, 8), (m.normal, 11)):
            vec.x, vec.y, vec.z = values[k], values[k + 1], values[k + 2]
        m.stiffness = values[14]
        return m
    return render


OLD_TOPIC = 'tissue/force_model'   # where the Float64MultiArray model was sent before


class _OldBytes:
    """The force model as the std_msgs/Float64MultiArray it was sent as before the typed
    message (one dimension labelled core/local_model.LABEL, FIELDS in order), kept
    serialised: a render packs the values in place of the data; a parse reads them there."""

    def __init__(self):
        import struct
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension
        from hapticsub_ros.core.local_model import LABEL, SIZE
        probe = [1e300 / (k + 7.0) for k in range(SIZE)]
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=LABEL, size=SIZE, stride=SIZE)]
        msg.data = probe
        raw = bytearray(serialize_message(msg))
        self.offset = raw.find(struct.pack(f'<{SIZE}d', *probe))
        self.template = raw
        self._pack = struct.Struct(f'<{SIZE}d').pack_into
        self._unpack = struct.Struct(f'<{SIZE}d').unpack_from

    def render(self, values):
        out = bytearray(self.template)
        self._pack(out, self.offset, *values)
        return bytes(out)

    def parse(self, data):
        if len(data) == len(self.template) and data[:self.offset] == self.template[:self.offset]:
            return list(self._unpack(data, self.offset))
        return None


class _FromList:
    """The pose callback's model output through FIELDS values, as before the typed message
    (`render_model(m)` = `render(m.to_list())`)."""

    def __init__(self, render):
        self.render_model = lambda m: render(m.to_list())


def pose_callback(cycles):
    """{variant: step times [us]} of the simulation node's on_pose."""
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import Float64MultiArray
    from hapticsub_interfaces.msg import LocalForceModel
    from hapticsub_ros.nodes import convert, transport
    from hapticsub_ros.nodes.interface import FORCE_MODEL_TOPIC
    from hapticsub_ros.nodes.simulation_node import Simulation
    transport.configure()
    rclpy.init(args=['--ros-args', '-p', 'scene:=flat_patch'])
    sim = Simulation()
    sink = rclpy.create_node('bench_interfaces_sink')
    for kind, topic in ((LocalForceModel, FORCE_MODEL_TOPIC),
                        (Float64MultiArray, OLD_TOPIC)):
        sink.create_subscription(kind, topic, lambda _m: None, qos_profile_sensor_data,
                                 raw=True)
    typed_pub = sim.model_pub
    old_pub = sim.create_publisher(Float64MultiArray, OLD_TOPIC,
                                   qos_profile_sensor_data)
    variants = {'typed bytes': (sim.model_out, typed_pub),
                'old bytes': (_FromList(_OldBytes().render), old_pub),
                'typed objects': (_FromList(_typed_objects(sim.frame)), typed_pub)}
    pose = convert.pose_bytes(sim.frame)
    rest = sim.sim.coarse.node_rest[sim.scene.contact_node]
    times = {name: [] for name in variants}
    stamp = 1_000_000_000
    try:
        rng = np.random.default_rng(0)
        order = [name for _ in range(cycles) for name in rng.permutation(list(variants))]
        for name in order:
            sim.model_out, sim.model_pub = variants[name]
            for k in range(CYCLE):
                depth = DEPTH * (1 - abs(1 - 2 * k / CYCLE))
                stamp += 1_000_000
                data = pose.render(*divmod(stamp, 1_000_000_000), rest[0], rest[1],
                                   rest[2] + 1e-3 - depth, 0.0, 0.0, 0.0, 1.0)
                t0 = time.perf_counter_ns()
                sim.on_pose(data)
                times[name].append((time.perf_counter_ns() - t0) * 1e-3)
    finally:
        sink.destroy_node()
        sim.destroy_node()
        rclpy.try_shutdown()
    # (cycles, CYCLE) per variant; the first cycle warms up.
    return {k: np.array(v).reshape(-1, CYCLE)[1:] for k, v in times.items()}


def conversions(rounds=20, n=2000):
    """{row: median ns a call} of the conversions alone, interleaved in rounds."""
    from rclpy.serialization import deserialize_message, serialize_message
    from hapticsub_interfaces.msg import HapticFrame, LocalForceModel
    from hapticsub_ros.nodes import convert
    from hapticsub_ros.recording.bags import pack_haptic_frame
    values = [12.0, 345.0, 0.01, 0.02, -0.003, 0.1, 0.2, 1.5, 0.01, 0.02, 0.0, 0.0, 0.0, 1.0,
              120.0, 1.0]
    typed, old = convert.LocalModelBytes(), _OldBytes()
    from hapticsub_ros.core.local_model import LocalForceModel as Model
    model = Model.from_list(values)
    objects = _typed_objects(convert.FRAME)
    typed_raw, old_raw = typed.render(values), old.render(values)
    frame = HapticFrame(contact_node=3, depth=0.01, rings=2, kh_area=50.0, km_area=50.0,
                        step_time_us=20.0, energy=1e-3)
    cases = {
        'model render: typed bytes of the object (LocalModelBytes.render_model)':
            lambda: typed.render_model(model),
        'model render: typed bytes of a list (LocalModelBytes.render)':
            lambda: typed.render(values),
        'model render: old bytes of the object (_OldBytes.render(m.to_list()))':
            lambda: old.render(model.to_list()),
        'model render: old bytes of a list (_OldBytes.render)': lambda: old.render(values),
        'model render: typed objects (fill + serialize_message)':
            lambda: serialize_message(objects(values)),
        'model read: typed bytes (LocalModelBytes.parse)':
            lambda: convert.LocalModelBytes.parse(typed_raw),
        'model read: old bytes (_OldBytes.parse)': lambda: old.parse(old_raw),
        'model read: typed objects (deserialize_message)':
            lambda: deserialize_message(typed_raw, LocalForceModel),
        'HapticFrame: hand-packed (pack_haptic_frame)': lambda: pack_haptic_frame(
            12, 345, (0.01, 0.02, -0.003), (0.1, 0.2, 1.5), 3, 0.01, 2, 50.0, 50.0, 20.0, 1e-3),
        'HapticFrame: generated class (fill + serialize_message)':
            lambda: serialize_message(HapticFrame(
                contact_node=3, depth=0.01, rings=2, kh_area=50.0, km_area=50.0,
                step_time_us=20.0, energy=1e-3)),
        'HapticFrame: serialize_message of a filled object': lambda: serialize_message(frame),
    }
    samples = {k: [] for k in cases}
    for _ in range(rounds):
        for name, call in cases.items():
            t0 = time.perf_counter_ns()
            for _ in range(n):
                call()
            samples[name].append((time.perf_counter_ns() - t0) / n)
    return {k: float(np.median(v)) for k, v in samples.items()}


def report(steps, calls, cycles):
    """The tables; `steps` {variant: (cycles, CYCLE) step times [us]}."""
    base = np.median(steps['old bytes'], axis=1)
    lines = ['# Typed interfaces in the 1 kHz paths', '',
             f'Machine: {machine()}. Command: `.venv/bin/python benchmarks/bench_interfaces.py '
             f'--cycles {cycles}` (one process; the variants in turns, cycle by cycle, in a '
             'random order each round).', '',
             '## The simulation node\'s pose callback (default scene, press cycles to 15 mm)',
             '', 'The ratio is of each round\'s medians (one cycle of each variant a round): '
             'the median of the rounds, and the middle half of them.', '',
             '| force model sent as | steps | median [us] | p90 [us] | p99 [us] | '
             'median / old bytes, by round |', '| --- | --- | --- | --- | --- | --- |']
    for name, t in steps.items():
        ratio = np.median(t, axis=1) / base
        lines.append(f'| {name} | {t.size} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} | '
                     f'{np.percentile(t, 99):.1f} | {np.median(ratio):.3f} '
                     f'[{np.percentile(ratio, 25):.3f}, {np.percentile(ratio, 75):.3f}] |')
    lines += ['', '## The conversions alone (median of 20 rounds of 2000 calls)', '',
              '| conversion | ns a call |', '| --- | --- |']
    lines += [f'| {name} | {ns:.0f} |' for name, ns in calls.items()]
    return '\n'.join(lines) + '\n'


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--cycles', type=int, default=20, help='press cycles per variant')
    parser.add_argument('--out', default='', help='also write the report there')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', '87')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    steps = pose_callback(args.cycles + 1)
    emit(report(steps, conversions(), args.cycles), args.out)


if __name__ == '__main__':
    main()
