"""Which stylus backend a device driver runs, as a spec (kind, keyword arguments).

The driver chooses the spec from its parameters (`backend_spec`); the force loop's process,
which owns the device, builds the backend from it (`make_backend`). No ROS here: `param` is
any callable `param(name[, default])` that returns a parameter's value (the default
given where the scene sets it).
"""
from hapticsub_ros.core.errors import InputError

# Every backend's name, the one list of them (the CLI, the launch file and the driver's
# parameter take their choices from it).
KINDS = ('scripted', 'bag', 'openhaptics')


def backend_spec(param):
    """(kind, keyword arguments) of the backend that the `backend` parameter names, each
    checked here (a bad trajectory, bag or offset is refused before any loop starts).

    Raises InputError with the reason, naming the parameter.
    """
    backend = param('backend')
    if backend == 'scripted':
        return 'scripted', _scripted(param)
    if backend == 'bag':
        from hapticsub_ros.devices.bag import BagStylus
        from hapticsub_ros.recording.bags import BagError
        args = dict(path=param('bag_path'), rate=param('bag_rate'), pace=param('bag_pace'))
        try:
            BagStylus(**args)
        except (BagError, ValueError) as exc:
            raise InputError(str(exc)) from None
        return 'bag', args
    if backend == 'openhaptics':
        offset = param('device_offset_m')
        if len(offset) != 3:
            raise InputError(f"parameter 'device_offset_m' must be 3 numbers [m], got {offset}")
        # Opened once, in the loop's process (a second open of a device fails).
        return 'openhaptics', dict(device_name=param('device_name'), offset_m=list(offset),
                                   scale=param('workspace_scale'))
    raise InputError(f"parameter 'backend' must be one of {', '.join(KINDS)}, got "
                     f'{backend!r}')


def _scripted(param):
    """The scene's scripted stylus (ScriptedStylus.for_scene's defaults), with the
    trajectory, depth, ramp and hold parameters declared at the scene's values."""
    from hapticsub_ros.core.files.config import ConfigError, load_scene
    from hapticsub_ros.core.surface.mesh import MeshError
    from hapticsub_ros.devices.scripted import ScriptedStylus, scene_arguments, \
        scene_defaults
    scene_name = param('scene')
    try:
        scene = load_scene(scene_name) if scene_name else None
        defaults = scene_defaults(scene)
        chosen = {key: param(key, value) for key, value in defaults.items()}
        at = param('press_at_m', _contact_point(scene))
        args = scene_arguments(scene, seed=param('seed'),
                               press_at=None if scene is not None and
                               list(at) == _contact_point(scene) else at, **chosen)
    except (ConfigError, MeshError) as exc:
        raise InputError(str(exc)) from None
    try:
        ScriptedStylus(**args)   # a bad trajectory is refused here, before the loop starts
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return args


def _contact_point(scene):
    """The scene's contact node at rest [m] (the origin without a scene), as a list."""
    if scene is None:
        return [0.0, 0.0, 0.0]
    v, _f = scene.build_vertices_faces()
    return [float(x) for x in v[scene.contact_node]]


def make_backend(spec):
    """Build a backend from its spec (kind, keyword arguments): done in the loop's process,
    which owns the device."""
    kind, kwargs = spec
    if kind == 'scripted':
        from hapticsub_ros.devices.scripted import ScriptedStylus
        return ScriptedStylus(**kwargs)
    if kind == 'bag':
        from hapticsub_ros.devices.bag import BagStylus
        return BagStylus(**kwargs)
    if kind == 'openhaptics':
        from hapticsub_ros.devices.openhaptics import OpenHapticsStylus
        return OpenHapticsStylus(**kwargs)
    raise ValueError(f'unknown backend {kind!r}')
