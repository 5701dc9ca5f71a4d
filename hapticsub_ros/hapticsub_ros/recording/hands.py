"""Sessions of several named instruments on one tissue: made offline, and replayed.

Each instrument's topics are under its name (`recording/session.SessionWriter`): its frames
`left/haptic/frame` in the order the simulation stepped them (their log times interleave
with the other instruments'), its poses, buttons, wrenches, force models, and its events
`left/haptic/event`. Besides the events a step makes (subdivide, slip, ...), the events of
what came from outside between steps are recorded, each with the step count it followed:

- `live` / `quiet`: the instrument's poses started, or stopped for the watchdog's time (its
  contact released): the poses present share the haptic period, each stepping h / their
  number;
- `grasp` / `ungrasp`: its grasper closed while touching, or opened while grasping.

A replay applies them after the same step, so that it steps every frame with the same
instruments live, the same h and the same grasps: a same-build replay is exact.
"""
import numpy as np

from hapticsub_ros.core.local_model import message_values
from hapticsub_ros.recording.bags import read_frames, read_topic

#: Events recorded from outside the step, applied by a replay after the step they follow.
INPUT_EVENTS = ('live', 'quiet', 'grasp', 'ungrasp')


def prefix_of(name):
    """The topic prefix of instrument `name` in a session bag ('' for the unnamed one)."""
    return f'{name}/' if name else ''


def model_values(msg):
    """core/local_model.FIELDS values of a recorded force model: a LocalForceModel, or the
    Float64MultiArray of older bags."""
    if hasattr(msg, 'data'):
        return np.asarray(msg.data, dtype=np.float64)
    return np.array(message_values(msg)[0], dtype=np.float64)


def apply_input(sim, live, index, event):
    """Do what an input event says to instrument `index` of `sim`; `live` the set of live
    instruments, updated."""
    if event == 'live':
        live.add(index)
    elif event == 'quiet':
        live.discard(index)
        sim.release(index)
    else:
        sim.set_grasp(index, event == 'grasp')


def shared_step(sim, live):
    """The step of one pose [s]: h over the live instruments when several share the tissue
    (None: the simulator's own, a single instrument)."""
    return sim.h / max(1, len(live)) if len(sim.instruments) > 1 else None


def replay_hands(path, sim, topics, curve):
    """Step `sim` (built for the bag's instruments) on every instrument's frames in their
    recorded order, the input events applied after the step they follow. Returns
    (recorded forces, produced forces, model errors) in that order."""
    from hapticsub_ros.core.sim.force_curve import model_of
    steps, inputs, models = [], {}, {}
    for i, inst in enumerate(sim.instruments):
        prefix = prefix_of(inst.name)
        frames = read_frames(path, prefix + 'haptic/frame')
        steps += [(int(frames['log_ns'][j]), i, j, frames) for j in range(len(frames['log_ns']))]
        if prefix + 'haptic/event' in topics:
            for _log, m in read_topic(path, prefix + 'haptic/event'):
                if m.event in INPUT_EVENTS or m.event == 'reanchor':
                    inputs.setdefault(int(m.step), []).append((i, m))
        if curve is not None and prefix + 'tissue/local_force_model' in topics:
            for _log, m in read_topic(path, prefix + 'tissue/local_force_model'):
                values = model_values(m)
                models[(i, int(values[0]) * 1_000_000_000 + int(values[1]))] = values
    steps.sort(key=lambda s: (s[0], s[1]))
    live = set()
    recorded, produced, model_errors = [], [], []
    for _log, i, j, frames in steps:
        stamp = int(frames['stamp_ns'][j])
        for index, m in inputs.pop(sim.counters.steps, []):
            if m.event == 'reanchor':
                continue
            apply_input(sim, live, index, m.event)
        reanchor = any(m.event == 'reanchor' and index == i and
                       int(m.stamp.sec) * 1_000_000_000 + int(m.stamp.nanosec) == stamp
                       for index, m in inputs.get(sim.counters.steps + 1, []))
        tip = frames['stylus'][j]
        force = sim.step(tip, stamp * 1e-9, instrument=i, reanchor=reanchor,
                         h=shared_step(sim, live))
        recorded.append(frames['force'][j])
        produced.append(np.full(3, np.nan) if force is None else force)
        if force is not None and (i, stamp) in models:
            again = np.array(model_of(sim, curve, tip, force, stamp, i).to_list())
            want = models[(i, stamp)]
            model_errors.append(float(np.max(np.abs(again - want) / (1.0 + np.abs(want)))))
    return np.array(recorded).reshape(-1, 3), np.array(produced).reshape(-1, 3), model_errors
