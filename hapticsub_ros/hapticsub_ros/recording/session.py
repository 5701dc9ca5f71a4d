"""Recorded sessions: make one offline, write it as a bag, replay it against this build.

A session bag holds `haptic/frame` (hapticsub_interfaces/msg/HapticFrame, one per haptic
step, in the order the simulation processed them), `stylus/pose`, `tissue/wrench` and
`tissue/local_force_model` (the live topics), `haptic/event` (SubdivisionEvent), and in
metadata.yaml's custom_data the scene and tissue files' full text, so the replay uses
exactly the constants of the recording. Replay also reads the older layout that shipped
regression bags hold (hapticsub_ros/bags/): types named hapticsub_ros/msg/<Name>, and the
force model as a std_msgs/Float64MultiArray on `tissue/contact_model` (sweep_hemisphere).
"""
import json
import os
import tempfile
import time

import numpy as np

from hapticsub_ros.core.files.atomic_files import write_text
from hapticsub_ros.recording.hands import model_values, prefix_of
from hapticsub_ros.recording.metadata import MESH, MESH_NAME, SCENE, SCENE_NAME, SETTINGS, \
    TISSUE, TISSUE_NAME, mesh_extension, name_of, plain_name, settings_of, text
from hapticsub_ros.recording.bags import BagError, BagRecorder, bag_info, pack_haptic_frame, \
    read_frames, read_topic
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.sim.force_curve import ForceCurve, model_of
from hapticsub_ros.core.local_model import duration
from hapticsub_ros.core.sim.simulator import build_simulator

MODEL_TOPIC = 'tissue/local_force_model'
TOPICS = {'haptic/frame': 'hapticsub_interfaces/msg/HapticFrame',
          'haptic/event': 'hapticsub_interfaces/msg/SubdivisionEvent',
          'stylus/pose': 'geometry_msgs/msg/PoseStamped',
          'tissue/wrench': 'geometry_msgs/msg/WrenchStamped',
          MODEL_TOPIC: 'hapticsub_interfaces/msg/LocalForceModel'}
JOY = 'sensor_msgs/msg/Joy'
# Where older bags carry the force model (std_msgs/Float64MultiArray of FIELDS): the shipped
# bag sweep_hemisphere does.
OLD_MODEL_TOPICS = ('tissue/contact_model',)


def _read(path):
    with open(path, encoding='utf-8') as fh:
        return fh.read()


def sim_settings(sim):
    """What a simulator was built with beyond its scene file (the simulation node's `rings`,
    `integrator` and `contact` parameters override the scene's): recorded in a session bag
    so that its replay builds the same simulator."""
    out = {'rings': sim.rings, 'integrator': sim.method, 'contact': sim.contact_kind,
           'tool_radius': sim.tool_radius}
    names = [i.name for i in sim.instruments]
    if names != ['']:
        out['instruments'] = names
    return out


class SessionWriter:
    """Writes a session bag: frames, poses, wrenches and events, scene/tissue embedded, and
    `settings` (`sim_settings`) when given. Named instruments (`settings['instruments']`)
    each have their topics under their name (`left/haptic/frame`, `left/stylus/pose`,
    `left/stylus/buttons`, ...; `recording/hands.py`)."""

    def __init__(self, path, scene, tissue, *, storage='mcap', segment_s=1.0,
                 background=False, settings=None):
        custom = {SCENE_NAME: plain_name(scene.path, "key 'scene.name'", scene.name),
                  SCENE: _read(scene.path), TISSUE: _read(tissue.path),
                  TISSUE_NAME: plain_name(tissue.path, "key 'tissue.name'", tissue.name)}
        if settings is not None:
            custom[SETTINGS] = json.dumps(settings, sort_keys=True)
        if scene.geometry['type'] == 'mesh_file':
            # The mesh goes into the bag too, so that the replay needs nothing beside it.
            mesh_path = scene.geometry['file']
            if not os.path.isabs(mesh_path):
                mesh_path = os.path.join(os.path.dirname(scene.path), mesh_path)
            try:
                custom[MESH] = _read(mesh_path)
            except UnicodeDecodeError:
                raise BagError(f'{mesh_path}: a binary mesh cannot be embedded in a session '
                               'bag; use OBJ or ASCII PLY') from None
            custom[MESH_NAME] = 'mesh' + os.path.splitext(mesh_path)[1].lower()
        self.bag = BagRecorder(path, storage=storage, segment_s=segment_s,
                               custom_data=custom, background=background)
        names = (settings or {}).get('instruments', [''])
        for name in names:
            for topic, msgtype in TOPICS.items():
                self.bag.add_topic(prefix_of(name) + topic, msgtype)
            if name:
                self.bag.add_topic(prefix_of(name) + 'stylus/buttons', JOY)
        self._ts = self.bag.store  # the bag's own: its serialisers are the ones warmed
        store = self._ts.types
        self._pose = store['geometry_msgs/msg/PoseStamped']
        self._wrench = store['geometry_msgs/msg/WrenchStamped']
        self._event = store['hapticsub_interfaces/msg/SubdivisionEvent']
        self._types = store
        # rosbags builds a type's serialiser on its first use (milliseconds): build them now,
        # not in the haptic step that first records an event.
        self._ts.serialize_cdr(self._event_msg(0, 'warm-up', 0, 0, 0),
                               TOPICS['haptic/event'])
        self._ts.serialize_cdr(self._pose_msg(0, np.zeros(3)), TOPICS['stylus/pose'])
        self._ts.serialize_cdr(self._wrench_msg(0, np.zeros(3)), TOPICS['tissue/wrench'])
        self._ts.serialize_cdr(self._model_msg([0.0] * 16), TOPICS[MODEL_TOPIC])

    def _model_msg(self, values, valid_for_s=0.0):
        """A rosbags LocalForceModel of FIELDS `values` (core/local_model.FIELDS)."""
        t = self._types
        point, vector = t['geometry_msgs/msg/Point'], t['geometry_msgs/msg/Vector3']
        v = [float(x) for x in values]
        sec, nanosec = duration(valid_for_s)
        return t[TOPICS[MODEL_TOPIC]](
            header=self._header(int(v[0]) * 1_000_000_000 + int(v[1])), kind=int(v[15]),
            valid_for=t['builtin_interfaces/msg/Duration'](sec=sec, nanosec=nanosec),
            position=point(x=v[2], y=v[3], z=v[4]), force=vector(x=v[5], y=v[6], z=v[7]),
            anchor=point(x=v[8], y=v[9], z=v[10]), normal=vector(x=v[11], y=v[12], z=v[13]),
            stiffness=v[14])

    def model(self, log_ns, values, prefix=''):
        """Record the local force model sent with a step's wrench."""
        self.bag.write_message(prefix + MODEL_TOPIC, log_ns, self._model_msg(values))

    def buttons(self, log_ns, stamp_ns, buttons, prefix):
        """Record an instrument's stylus/buttons message (sensor_msgs/Joy)."""
        msg = self._types[JOY](header=self._header(stamp_ns), axes=np.zeros(0, np.float32),
                               buttons=np.asarray(buttons, dtype=np.int32))
        self.bag.write_message(prefix + 'stylus/buttons', log_ns, msg)

    def _header(self, stamp_ns):
        Time = self._types['builtin_interfaces/msg/Time']
        Header = self._types['std_msgs/msg/Header']
        return Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                 nanosec=int(stamp_ns % 1_000_000_000)),
                      frame_id='stylus_base')

    def frame(self, log_ns, stamp_ns, tip, force, info, kh, km, step_us, energy,
              live=True, prefix=''):
        """Record one haptic step (and, with `live`, its pose and wrench messages)."""
        sec, nsec = int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000)
        self.bag.write(prefix + 'haptic/frame', log_ns, pack_haptic_frame(
            sec, nsec, tip, force, info.contact, info.depth, info.rings, kh, km, step_us,
            energy))
        if live:
            self.bag.write_message(prefix + 'stylus/pose', log_ns,
                                   self._pose_msg(stamp_ns, tip))
            self.bag.write_message(prefix + 'tissue/wrench', log_ns,
                                   self._wrench_msg(stamp_ns, force))

    def _pose_msg(self, stamp_ns, tip):
        t = self._types
        return self._pose(header=self._header(stamp_ns), pose=t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=float(tip[0]), y=float(tip[1]),
                                                  z=float(tip[2])),
            orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)))

    def _wrench_msg(self, stamp_ns, force):
        Vector3 = self._types['geometry_msgs/msg/Vector3']
        return self._wrench(header=self._header(stamp_ns),
                            wrench=self._types['geometry_msgs/msg/Wrench'](
                                force=Vector3(x=float(force[0]), y=float(force[1]),
                                              z=float(force[2])),
                                torque=Vector3(x=0.0, y=0.0, z=0.0)))

    def _event_msg(self, stamp_ns, name, contact, n_nodes, step):
        Time = self._types['builtin_interfaces/msg/Time']
        return self._event(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                      nanosec=int(stamp_ns % 1_000_000_000)),
                           event=name, contact_node=int(contact), n_nodes=int(n_nodes),
                           step=int(step))

    def event(self, log_ns, stamp_ns, name, contact, n_nodes, step, prefix=''):
        """Record a subdivision event (or an instrument's: `recording/hands.py`)."""
        self.bag.write_message(prefix + 'haptic/event', log_ns,
                               self._event_msg(stamp_ns, name, contact, n_nodes, step))

    def close(self):
        self.bag.close()


def record_step(writer, sim, log_ns, stamp_ns, tip, force, step_us, live=True, prefix=''):
    """Write the frame (and event) of the step `sim` just made (by the instrument whose
    topics `prefix` names)."""
    info = sim.info
    mesh = sim.mesh
    # The scales are 1 without a subdivided contact: K'h, K'm are then Kh, Km.
    kh, km = info.kh_scale * sim.base_kh, info.km_scale * sim.base_km
    u, t = sim.energy()
    writer.frame(log_ns, stamp_ns, tip, force, info, kh, km, step_us, u + t, live=live,
                 prefix=prefix)
    if info.event:
        writer.event(log_ns, stamp_ns, info.event, info.contact, mesh.n_nodes,
                     sim.counters.steps, prefix=prefix)


def make_session(path, scene_name, stylus, *, tissue_name='', storage='mcap',
                 tool_radius=None):
    """Simulate a session offline (exact 1 ms steps) and write it as a bag; return the
    number of steps. `tool_radius` [m]: a ball tool (default the scene's).

    `stylus` is a stylus backend (devices/base.py's protocol: `read(now_ns)` returns a
    sample, None once finished), for instance `ScriptedStylus.for_scene(scene)`: recording
    plays what it is given and builds no device itself.
    """
    scene = load_scene(scene_name)
    tissue = load_tissue(tissue_name or scene.tissue)
    sim = build_simulator(scene, tissue, tool_radius=tool_radius)
    writer = SessionWriter(path, scene, tissue, storage=storage, segment_s=3600.0,
                           settings=sim_settings(sim))
    curve = ForceCurve.of_simulator(sim, scene.contact_node)
    t0 = 1_700_000_000_000_000_000
    k = 0
    try:
        while True:
            now = t0 + k * 1_000_000
            sample = stylus.read(now)
            if sample is None:
                break
            start = time.perf_counter_ns()
            force = sim.step(sample.position)
            step_us = (time.perf_counter_ns() - start) * 1e-3
            if force is not None:
                record_step(writer, sim, now, now, sample.position, force, step_us)
                writer.model(now, model_of(sim, curve, sample.position, force, now).to_list())
            k += 1
    finally:
        writer.close()
    return k


def _recorded_models(path, topics, sim, scene):
    """({stamp_ns: the local force model's values}, the scene's force curve) as recorded
    (under an old topic in bags of earlier releases); ({}, None) without."""
    topic = next((t for t in (MODEL_TOPIC, *OLD_MODEL_TOPICS) if t in topics), None)
    if topic is None:
        return {}, None
    models = {}
    for _, m in read_topic(path, topic):
        values = model_values(m)
        models[int(values[0]) * 1_000_000_000 + int(values[1])] = values
    return models, ForceCurve.of_simulator(sim, scene.contact_node)


def _rebuilt(path, custom, texts, settings, sim_override):
    """(scene, tissue, simulator) of a session bag, from the files it embeds.

    They are written under fixed names (scene.yaml, tissue.yaml, mesh.obj or mesh.ply) in
    a folder of the replay's own (tempfile) and read from there: no name or path from the
    bag's metadata or embedded scene becomes a path. A mesh_file scene reads the mesh the
    bag embeds, whatever file its scene names.
    """
    scene_name = name_of(path, custom, SCENE_NAME, 'scene')
    ext = mesh_extension(path, custom) if MESH in custom or MESH_NAME in custom else None
    with tempfile.TemporaryDirectory(prefix='hapticsub-replay-') as tmp:
        scene_path, tissue_path = os.path.join(tmp, 'scene.yaml'), os.path.join(tmp, 'tissue.yaml')
        write_text(scene_path, texts[SCENE])
        write_text(tissue_path, texts[TISSUE])
        scene, tissue = load_scene(scene_path), load_tissue(tissue_path)
        if scene.name == 'scene':   # the scene has no name key: its file's name in the bag
            scene.name = scene_name
        if scene.geometry['type'] == 'mesh_file':
            mesh_text, mesh_path = text(path, custom, MESH), os.path.join(tmp, f'mesh{ext}')
            write_text(mesh_path, mesh_text)
            scene.geometry = dict(scene.geometry, file=mesh_path)
        if sim_override is not None:
            sim_override(scene, tissue)
        # A bag recorded before its settings were: the embedded scene's own.
        sim = build_simulator(scene, tissue, rings=settings.get('rings'),
                              method=settings.get('integrator'),
                              contact_kind=settings.get('contact'),
                              tool_radius=settings.get('tool_radius'),
                              instruments=settings.get('instruments') or [''])
    return scene, tissue, sim




def replay(path, *, tolerance=None, sim_override=None):
    """Feed a session bag's frames through this build's core; compare the forces.

    Returns a dict: steps, max_error [N], max_at (step), first_bad (step or None),
    first_bad_values, tolerance [N]. The default tolerance is 1e-6 of the session's peak
    force (plus 1e-12 N): a same-build replay is exact, a 1% change of a spring constant
    is thousands of times larger.
    """
    topics, custom = bag_info(path)
    texts = {key: text(path, custom, key) for key in (SCENE, TISSUE)}
    settings = settings_of(path, custom)
    names = settings.get('instruments')
    frames = None if names else read_frames(path)
    if frames is not None and len(frames['stamp_ns']) == 0:
        raise BagError(f'{path}: holds no haptic/frame messages')
    scene, tissue, sim = _rebuilt(path, custom, texts, settings, sim_override)
    if names:
        from hapticsub_ros.recording.hands import replay_hands
        recorded, produced, model_errors = replay_hands(
            path, sim, topics, ForceCurve.of_simulator(sim, scene.contact_node))
        return _compared(recorded, produced, model_errors, tolerance)
    recorded = frames['force']
    produced = np.empty_like(recorded)
    # The live step saw each pose's time (a burst of lost poses is no jump) and re-anchored
    # where the recorded events say so.
    events = [m for _, m in (read_topic(path, 'haptic/event') if 'haptic/event' in topics
                             else [])]
    reanchored = {int(m.stamp.sec) * 1_000_000_000 + int(m.stamp.nanosec)
                  for m in events if m.event == 'reanchor'}
    grasps = {}     # the grasper's closing and opening, after the step they follow
    for m in events:
        if m.event in ('grasp', 'ungrasp'):
            grasps.setdefault(int(m.step), []).append(m.event == 'grasp')
    models, curve = _recorded_models(path, topics, sim, scene)
    model_errors = []
    for i, tip in enumerate(frames['stylus']):
        stamp = int(frames['stamp_ns'][i])
        for closed in grasps.pop(sim.counters.steps, ()):
            sim.set_grasp(0, closed)
        force = sim.step(tip, stamp * 1e-9, reanchor=stamp in reanchored)
        produced[i] = np.full(3, np.nan) if force is None else force
        if force is not None and stamp in models:
            again = np.array(model_of(sim, curve, tip, force, stamp).to_list())
            # Relative to each field's size: forces, metres, N/m side by side.
            model_errors.append(float(np.max(np.abs(again - models[stamp])
                                             / (1.0 + np.abs(models[stamp])))))
    return _compared(recorded, produced, model_errors, tolerance)


def _compared(recorded, produced, model_errors, tolerance):
    """`replay`'s result: the replayed forces against the recorded ones (a dropped input,
    NaN, differs infinitely), and the force models'."""
    if len(recorded) == 0:
        raise BagError('the bag holds no haptic frames')
    peak = float(np.linalg.norm(recorded, axis=1).max())
    tol = tolerance if tolerance is not None else 1e-6 * peak + 1e-12
    errors = np.linalg.norm(produced - recorded, axis=1)
    errors[~np.isfinite(errors)] = np.inf
    bad = np.flatnonzero(errors > tol)
    worst = int(np.argmax(errors))
    model_tol = 1e-6
    return {'steps': len(errors), 'max_error': float(errors[worst]), 'max_at': worst,
            'first_bad': int(bad[0]) if len(bad) else None,
            'first_bad_values': (recorded[bad[0]].tolist(), produced[bad[0]].tolist())
            if len(bad) else None, 'tolerance': tol, 'peak_force': peak,
            'models': len(model_errors),
            'model_max_error': max(model_errors) if model_errors else 0.0,
            'model_tolerance': model_tol,
            'models_ok': not model_errors or max(model_errors) <= model_tol}


def make_hands_session(path, scene, tissue, styluses, *, storage='mcap', tool_radius=None):
    """Simulate instruments `styluses` ({name: stylus backend}) on one tissue offline in
    exact 1 ms periods (each period every stylus with a sample steps h / their number, in
    the order given) and write the session bag; returns the number of steps. A stylus's
    first button closes its grasper (recording/hands.py)."""
    from hapticsub_ros.recording.hands import apply_input, shared_step
    names = list(styluses)
    sim = build_simulator(scene, tissue, tool_radius=tool_radius, instruments=names)
    writer = SessionWriter(path, scene, tissue, storage=storage, segment_s=3600.0,
                           settings=sim_settings(sim))
    curve = ForceCurve.of_simulator(sim, scene.contact_node)
    t0 = 1_700_000_000_000_000_000
    live, buttons, k = set(), {}, 0
    try:
        while True:
            now = t0 + k * 1_000_000
            samples = [(i, styluses[n].read(now)) for i, n in enumerate(names)]
            if all(s is None for _, s in samples):
                break
            for i, sample in samples:
                log, prefix = now + i, prefix_of(names[i])  # the order of the steps
                event = 'quiet' if sample is None and i in live else \
                    'live' if sample is not None and i not in live else ''
                if event:
                    apply_input(sim, live, i, event)
                    writer.event(log, now, event, sim.instruments[i].tracker.node,
                                 sim.mesh.n_nodes, sim.counters.steps, prefix=prefix)
                if sample is None:
                    continue
                closed = int(sample.buttons[0]) if len(sample.buttons) else 0
                if buttons.get(i, 0) != closed:
                    buttons[i] = closed
                    writer.buttons(log, now, sample.buttons, prefix)
                    event = sim.set_grasp(i, bool(closed))
                    if event:
                        writer.event(log, now, event, sim.instruments[i].tracker.node,
                                     sim.mesh.n_nodes, sim.counters.steps, prefix=prefix)
                start = time.perf_counter_ns()
                force = sim.step(sample.position, instrument=i, h=shared_step(sim, live))
                step_us = (time.perf_counter_ns() - start) * 1e-3
                if force is not None:
                    record_step(writer, sim, log, now, sample.position, force, step_us,
                                prefix=prefix)
                    writer.model(log, model_of(sim, curve, sample.position, force, now,
                                               i).to_list(), prefix=prefix)
            k += 1
    finally:
        writer.close()
    return sim.counters.steps
