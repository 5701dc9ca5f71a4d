"""Tissue and scene files: loading, validation, and building the mesh they describe.

Tissue file: a ROS 2 parameter file (`/**: {ros__parameters: {...}}`), SI units, loadable
with `--ros-args --params-file`:

    /**:
      ros__parameters:
        tissue:
          name: paper_default
          home_stiffness: 60.0      # Kh [N/m]
          mesh_stiffness: 60.0      # Km [N/m]
          node_mass: 0.001          # m [kg]
          damping: 0.2              # D [N s/m] per node
          # optional (core/laws.py; absent: linear, elastic springs as above):
          home_stiffening: 0.0      # b_h [1/m]: home spring k (e^(b s) - 1) / b
          mesh_stiffening: 0.0      # b_m [-]: mesh spring in strain, the same law
          relaxed_home_stiffness: 60.0  # Kh_inf [N/m] (<= home_stiffness, the instant one)
          relaxation_time_s: 1.0    # tau [s]: required with Kh_inf < Kh
        lut:                        # one table per scene it was calibrated on
          flat_patch:
            x_over_l: [...]         # strictly increasing, > 0
            ring1_kh_scale: [...]   # K'h / Kh
            ring1_km_scale: [...]   # K'm / Km
            ...
            provenance: {...}

Scene file: plain YAML with a `scene:` mapping (geometry, tissue, rings, integrator, contact,
tool, outputs, device). `rings` is 0-4 or `auto` (chosen per step from the contact's reach,
core/sim/ring_choice.py); `tool: {radius: R}` makes the tip a ball of R [m] (core/contact/ball.py). `contact` is `point` (the surface point under the tip is held: a slide has
no bumps) or `node` (the paper's nodal contact, the default for a file without
it, as older bags carry). Every error names the file and the key. `outputs.haptic`,
`outputs.record` and `device.backend`, which older files carry (recorded bags embed them),
are accepted and not read: the wrench is always published, a session is recorded with the
simulation's `record_bag` parameter, and the backend is the device driver's `backend`.
The sizes a scene gives its built-in geometry (flat patch `rings`, hemisphere
`subdivisions`) are bounded by core/limits.py, and `contact_node` must be a node of the
mesh (checked when the mesh is built; never counted from the end).
"""
from dataclasses import dataclass, field
import os

import numpy as np
import yaml

from hapticsub_ros.core.choices import AUTO_RINGS, CONTACTS, INTEGRATORS
from hapticsub_ros.core.files.config_keys import ConfigError, get_key, in_range  # noqa: F401
from hapticsub_ros.core.errors import shown
from hapticsub_ros.core.laws import LINEAR, TissueLaw
from hapticsub_ros.core.limits import MAX_FLAT_PATCH_RINGS, MAX_ICOSPHERE_SUBDIVISIONS, \
    MAX_NODES, MAX_YAML_DEPTH, MAX_YAML_FILE_BYTES, check_file
from hapticsub_ros.core.files.lut_files import LutTable, parse_lut  # noqa: F401
from hapticsub_ros.core.surface.mesh import flat_patch, hemisphere, make_mesh
from hapticsub_ros.core.surface.mesh_files import load_mesh
from hapticsub_ros.core.user_dirs import user_dir  # noqa: F401  (defined there)


# The ament_python package's folder (hapticsub_ros/) in a source tree: this file is
# hapticsub_ros/hapticsub_ros/core/files/config.py.
SOURCE_PACKAGE = os.path.abspath(os.path.join(os.path.dirname(__file__), *['..'] * 3))


def package_root():
    """Folder holding `config/` (the source tree, or the installed share folder)."""
    here = SOURCE_PACKAGE
    if os.path.isdir(os.path.join(here, 'config')):
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory('hapticsub_ros')
    except (ImportError, LookupError):
        return here


def installed():
    """True when the package runs from an install space, not from its source tree."""
    return not os.path.isdir(os.path.join(SOURCE_PACKAGE, 'config'))


def resolve(kind, name):
    """Path of a tissue or scene given by name or by path.

    A name is config/<kind>s/NAME.yaml of the package; from an install space a file of that
    name in `user_dir(kind)` (what the calibration wrote there) comes first.
    """
    if os.sep in name or name.endswith(('.yaml', '.yml')):
        return os.path.abspath(name)
    if installed():
        mine = os.path.join(user_dir(kind), f'{name}.yaml')
        if os.path.isfile(mine):
            return mine
    return os.path.join(package_root(), 'config', f'{kind}s', f'{name}.yaml')


# libyaml's safe loader where PyYAML has it: a tissue file with per-node factors is 200 KB,
# 0.4 s with the pure-Python loader, a tenth of that with libyaml.
YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def _read_yaml(path, kind):
    """The top-level mapping of a scene or tissue file; every failure one ConfigError line
    naming the file (and the line of a YAML error)."""
    check_file(path, MAX_YAML_FILE_BYTES, kind, ConfigError)
    try:
        with open(path, encoding='utf-8') as fh:
            data = yaml.load(fh, Loader=YAML_LOADER)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        at = f':{mark.line + 1}:{mark.column + 1}' if mark else ''
        raise ConfigError(f'{path}{at}: not valid YAML: {exc.problem or exc.context}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not UTF-8 text (byte {exc.start})') from None
    except OSError as exc:
        raise ConfigError(f'{path}: cannot be read ({exc.strerror or exc})') from None
    except (ValueError, OverflowError, RecursionError) as exc:
        # YAML's constructors: an integer of over 4300 digits, a date such as 2001-13-45
        raise ConfigError(f'{path}: a value YAML cannot build: {shown(str(exc))}') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    if not _depth_within(data, MAX_YAML_DEPTH):
        raise ConfigError(f'{path}: nested deeper than {MAX_YAML_DEPTH} levels of mappings '
                          'and lists (core/limits.py), or holding itself')
    return data


def _depth_within(data, limit):
    """True when no mapping or list in `data` lies more than `limit` levels deep. A shared
    container (a YAML alias) is walked again only when reached deeper than before, so an
    alias bomb costs its distinct containers times `limit`, not its size once expanded; one
    that holds itself is nested without end."""
    deepest, stack = {}, [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > limit:
            return False
        if deepest.get(id(node), 0) >= depth:
            continue
        deepest[id(node)] = depth
        items = node.values() if isinstance(node, dict) else node
        stack += [(c, depth + 1) for c in items if isinstance(c, (dict, list))]
    return True


OUTPUTS = ('mesh',)                     # what a scene can switch off
LEGACY_OUTPUTS = ('haptic', 'record')   # accepted in old files, not read
LEGACY_DEVICE = ('backend',)


GRASP_MAX_FORCE_N = 3.0     # Tissue.grasp_max_force_n's default [N]


@dataclass
class Tissue:
    """Tissue constants (SI) and its calibrated look-up tables per scene."""

    name: str
    home_stiffness: float   # Kh [N/m]
    mesh_stiffness: float   # Km [N/m]
    node_mass: float        # m [kg]
    damping: float          # D [N s/m]
    # A grasp slips once its force exceeds this [N]: chosen, not measured (a few newtons,
    # the order a laparoscopic grasper holds soft tissue with); a tissue file may set it.
    grasp_max_force_n: float = GRASP_MAX_FORCE_N
    description: str = ''
    source: str = ''
    lut: dict = field(default_factory=dict)
    path: str = ''
    law: TissueLaw = LINEAR   # stiffening and relaxation (core/laws.py)
    # Kh_inf [N/m] as the file gives it (None: no key; the law's p = 1 - Kh_inf / Kh
    # does not give it back to the bit, and the node declares the file's value)
    relaxed_home_stiffness: float = None

    def relaxed_stiffness(self):
        """Kh_inf [N/m]: the file's value, else the law's Kh (1 - p)."""
        if self.relaxed_home_stiffness is not None:
            return float(self.relaxed_home_stiffness)
        return float(self.home_stiffness * (1.0 - self.law.relax_part))


def _law(path, t, kh):
    """The tissue's `laws.TissueLaw` from its optional keys (absent: linear, elastic), and
    Kh_inf as the file gives it (None without the key)."""
    w = 'tissue.'

    def opt(key, default, low, high, unit):
        return in_range(path, w + key, get_key(path, t, key, float, required=False,
                                               default=default, where=w), low, high, unit)
    relaxed = opt('relaxed_home_stiffness', kh, 1e-6, kh, 'N/m (at most home_stiffness)')
    if relaxed < kh and 'relaxation_time_s' not in t:
        raise ConfigError(f"{path}: key 'tissue.relaxation_time_s' is missing (needed with "
                          f"relaxed_home_stiffness below home_stiffness)")
    law = TissueLaw(home_b=opt('home_stiffening', 0.0, 0.0, 1e4, '1/m'),
                    mesh_b=opt('mesh_stiffening', 0.0, 0.0, 100.0, '(per unit strain)'),
                    relax_part=1.0 - relaxed / kh,
                    relax_tau=opt('relaxation_time_s', 1.0, 1e-3, 1e4, 's'))
    return law, (relaxed if 'relaxed_home_stiffness' in t else None)


def load_tissue(name_or_path):
    """Read and validate a tissue parameter file (see the module docstring)."""
    path = resolve('tissue', name_or_path)
    data = _read_yaml(path, 'tissue')
    if len(data) != 1:
        raise ConfigError(f"{path}: expected one node key (such as '/**') at the top level")
    node_key = next(iter(data))
    params = data[node_key]
    if not isinstance(params, dict) or 'ros__parameters' not in params:
        raise ConfigError(f"{path}: key '{node_key}.ros__parameters' is missing")
    params = get_key(path, params, 'ros__parameters', dict, where=f'{node_key}.')
    t = get_key(path, params, 'tissue', dict)
    w = 'tissue.'
    tissue = Tissue(
        name=get_key(path, t, 'name', str, where=w),
        home_stiffness=in_range(path, w + 'home_stiffness',
                                get_key(path, t, 'home_stiffness', float, where=w),
                                1e-6, 1e7, 'N/m'),
        mesh_stiffness=in_range(path, w + 'mesh_stiffness',
                                get_key(path, t, 'mesh_stiffness', float, where=w),
                                0.0, 1e7, 'N/m'),
        node_mass=in_range(path, w + 'node_mass', get_key(path, t, 'node_mass', float, where=w),
                           1e-9, 10.0, 'kg'),
        damping=in_range(path, w + 'damping', get_key(path, t, 'damping', float, where=w),
                         0.0, 1e4, 'N s/m'),
        grasp_max_force_n=in_range(path, w + 'grasp_max_force_n', get_key(
            path, t, 'grasp_max_force_n', float, required=False, default=GRASP_MAX_FORCE_N,
            where=w), 1e-3, 1e4, 'N'),
        description=get_key(path, t, 'description', str, required=False, default='', where=w),
        source=get_key(path, t, 'source', str, required=False, default='', where=w),
        path=path)
    tissue.law, tissue.relaxed_home_stiffness = _law(path, t, tissue.home_stiffness)
    luts = get_key(path, params, 'lut', dict, required=False, default={})
    for scene, table in luts.items():
        tissue.lut[scene] = parse_lut(path, f'lut.{scene}.', table)
    return tissue


@dataclass
class Scene:
    """A scene: geometry, tissue, subdivision and what it runs and publishes."""

    name: str
    geometry: dict
    tissue: str
    rings: int = 2                # choices.AUTO_RINGS: chosen from the contact's reach
    integrator: str = 'auto'
    time_step: float = 1e-3
    origin: tuple = (0.0, 0.0, 0.0)
    contact_node: int = 0
    contact: str = 'node'
    tool_radius: float = 0.0      # a ball-tipped tool's radius [m] (core/contact/ball.py); 0: a point
    calibration_samples: int = 1
    node_corrections: bool = True
    outputs: dict = field(default_factory=dict)
    device: dict = field(default_factory=dict)
    path: str = ''

    def build_vertices_faces(self):
        """(vertices, faces) of the scene geometry, in stylus_base (origin applied)."""
        g = self.geometry
        kind = g['type']
        if kind == 'flat_patch':
            v, f = flat_patch(int(g.get('rings', 6)), float(g.get('element_size', 0.03)))
        elif kind == 'hemisphere':
            v, f = hemisphere(int(g.get('subdivisions', 2)), float(g.get('radius', 0.1)))
        else:
            mesh_path = g['file']
            if not os.path.isabs(mesh_path):
                mesh_path = os.path.join(os.path.dirname(self.path), mesh_path)
            v, f = load_mesh(mesh_path, scale=float(g.get('scale', 1.0)))
        if not 0 <= self.contact_node < len(v):
            raise ConfigError(f"{self.path or self.name}: key 'scene.contact_node' must be a "
                              f'node of the mesh, 0..{len(v) - 1}, got {self.contact_node}')
        return v + np.asarray(self.origin, dtype=np.float64), f

    def build_mesh(self, tissue):
        """The coarse Mesh at rest with the tissue's constants."""
        v, f = self.build_vertices_faces()
        return make_mesh(v, f, kh=tissue.home_stiffness, km=tissue.mesh_stiffness,
                         mass=tissue.node_mass, damping=tissue.damping, source=self.path,
                         law=tissue.law)


GEOMETRIES = {'flat_patch': {'rings': int, 'element_size': float},
              'hemisphere': {'subdivisions': int, 'radius': float},
              'mesh_file': {'file': str, 'scale': float}}


# The builders' sizes a scene sets (core/limits.py): (largest value, what it builds).
SIZE_LIMITS = {('flat_patch', 'rings'): (MAX_FLAT_PATCH_RINGS, 'a flat patch'),
               ('hemisphere', 'subdivisions'): (MAX_ICOSPHERE_SUBDIVISIONS, 'an icosphere')}


def _contact_node(path, s):
    """The scene's `contact_node`: a node index >= 0 (its range is checked against the
    mesh when it is built, `Scene.build_vertices_faces`; never counted from the end)."""
    node = get_key(path, s, 'contact_node', int, required=False, default=0, where='scene.')
    if node < 0:
        raise ConfigError(f"{path}: key 'scene.contact_node' must be a node index >= 0, "
                          f'got {node}')
    return node


def _samples(path, s):
    n = get_key(path, s, 'calibration_samples', int, required=False, default=1, where='scene.')
    if not 1 <= n <= 20:
        raise ConfigError(f"{path}: key 'scene.calibration_samples' must be in 1..20, got {n}")
    return n


def _tool_radius(path, s):
    """The scene's `tool: {radius: R}` [m] (0 without the key)."""
    tool = get_key(path, s, 'tool', dict, required=False, default={}, where='scene.')
    for key in tool:
        if key != 'radius':
            raise ConfigError(f"{path}: key 'scene.tool.{key}' is unknown (radius)")
    radius = get_key(path, tool, 'radius', float, required=False, default=0.0,
                     where='scene.tool.')
    if radius < 0.0:
        raise ConfigError(f"{path}: key 'scene.tool.radius' must be >= 0 [m], got {radius:g}")
    return radius


def load_scene(name_or_path):
    """Read and validate a scene file."""
    path = resolve('scene', name_or_path)
    data = _read_yaml(path, 'scene')
    s = get_key(path, data, 'scene', dict)
    w = 'scene.'
    geometry = get_key(path, s, 'geometry', dict, where=w)
    kind = get_key(path, geometry, 'type', str, where=w + 'geometry.')
    if kind not in GEOMETRIES:
        raise ConfigError(f"{path}: key 'scene.geometry.type' must be one of "
                          f"{sorted(GEOMETRIES)}, got {shown(kind)}")
    for key, typ in GEOMETRIES[kind].items():
        required = kind == 'mesh_file' and key == 'file'
        value = get_key(path, geometry, key, typ, required=required, where=w + 'geometry.')
        if typ in (int, float) and value is not None and value <= 0:
            raise ConfigError(f"{path}: key 'scene.geometry.{key}' must be > 0, got {value}")
        limit = SIZE_LIMITS.get((kind, key))
        if limit is not None and value is not None and value > limit[0]:
            raise ConfigError(f"{path}: key 'scene.geometry.{key}' must be at most {limit[0]} "
                              f'({limit[1]} of at most {MAX_NODES} nodes, core/limits.py), '
                              f'got {value}')
    if s.get('rings') == 'auto':     # chosen from the contact's reach (core/sim/ring_choice.py)
        rings = AUTO_RINGS
    else:
        rings = get_key(path, s, 'rings', int, required=False, default=2, where=w)
        if not 0 <= rings <= 4:
            raise ConfigError(f"{path}: key 'scene.rings' must be in 0..4 or auto, got {rings}")
    integrator = get_key(path, s, 'integrator', str, required=False, default='auto', where=w)
    if integrator not in INTEGRATORS:
        raise ConfigError(f"{path}: key 'scene.integrator' must be one of {INTEGRATORS}, "
                          f"got {shown(integrator)}")
    contact = get_key(path, s, 'contact', str, required=False, default='node', where=w)
    if contact not in CONTACTS:
        raise ConfigError(f"{path}: key 'scene.contact' must be one of {CONTACTS}, "
                          f"got {shown(contact)}")
    dt = in_range(path, w + 'time_step', get_key(path, s, 'time_step', float, required=False,
                                                 default=1e-3, where=w), 1e-5, 0.01, 's')
    origin = s.get('origin', [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)):
        raise ConfigError(f"{path}: key 'scene.origin' must be a list of three numbers [m]")
    outputs = get_key(path, s, 'outputs', dict, required=False, default={}, where=w)
    for key in outputs:
        if key not in OUTPUTS + LEGACY_OUTPUTS:
            raise ConfigError(f"{path}: key 'scene.outputs.{key}' is unknown "
                              f"({', '.join(OUTPUTS)})")
        get_key(path, outputs, key, bool, where=w + 'outputs.')
    device = get_key(path, s, 'device', dict, required=False, default={}, where=w)
    for key, value in device.items():   # read by devices/scripted.py: scalars only
        if isinstance(value, (list, dict)):
            raise ConfigError(f"{path}: key 'scene.device.{key}' must be a number or a "
                              f'string, got {shown(value)}')
    return Scene(name=get_key(path, s, 'name', str, required=False,
                              default=os.path.splitext(os.path.basename(path))[0], where=w),
                 geometry=geometry, tissue=get_key(path, s, 'tissue', str, where=w),
                 rings=rings, integrator=integrator, time_step=dt,
                 origin=tuple(float(v) for v in origin),
                 contact_node=_contact_node(path, s),
                 contact=contact, tool_radius=_tool_radius(path, s),
                 calibration_samples=_samples(path, s),
                 node_corrections=get_key(path, s, 'node_corrections', bool, required=False,
                                          default=True, where=w),
                 outputs={'mesh': True, **{k: v for k, v in outputs.items()
                                           if k in OUTPUTS}},
                 device={k: v for k, v in device.items() if k not in LEGACY_DEVICE},
                 path=path)
