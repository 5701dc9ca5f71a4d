"""The package's architecture, checked: layers whose imports point one way, no import cycle,
short functions, narrow kernels, small modules and classes, no history in the package, and
every path that code and docs cite exists.

Layers, from the top: tools -> nodes -> devices -> recording, calibration -> core. A module
may import its own layer and the layers below it; recording and calibration, side by side,
import neither each other nor anything above. Only nodes/ and tools/ touch rclpy.
"""
import ast
import functools
import os
import re

import pytest

from ros_helpers import PACKAGE_DIR, ROOT

PACKAGE = os.path.join(PACKAGE_DIR, 'hapticsub_ros')   # the Python package
LAYERS = {'core': 0, 'recording': 1, 'calibration': 1, 'devices': 2, 'nodes': 3, 'tools': 4}
MAX_LINES = 80


def modules():
    """{dotted name: path} of every module of the package."""
    out = {}
    for root, _dirs, files in os.walk(PACKAGE):
        for name in files:
            if name.endswith('.py'):
                path = os.path.join(root, name)
                rel = os.path.relpath(path, PACKAGE_DIR)[:-3].replace(os.sep, '.')
                out[rel[:-len('.__init__')] if rel.endswith('.__init__') else rel] = path
    return out


def imports(path):
    """Every module an import statement in `path` names, at module level or inside a
    function (a lazy import is a dependency too)."""
    names = []
    for node in ast.walk(ast.parse(open(path, encoding='utf-8').read())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:   # relative: resolve against the importing package
                pkg = os.path.relpath(os.path.dirname(path), PACKAGE_DIR).replace(os.sep, '.')
                base = '.'.join(pkg.split('.')[:len(pkg.split('.')) - node.level + 1]
                                + ([base] if base else []))
            names.append(base)
            names += [f'{base}.{a.name}' for a in node.names]
    return names


def layer(module):
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else None   # None: the package's own __init__


def own_imports():
    """{module: set of package modules it imports}."""
    mods = modules()
    return {m: {n for n in imports(p) if n in mods} - {m} for m, p in mods.items()}


def test_no_module_sits_loose_at_the_package_root():
    loose = [n for n in os.listdir(PACKAGE) if n.endswith('.py') and n != '__init__.py']
    assert loose == []
    assert {layer(m) for m in modules()} - {None} == set(LAYERS)


def test_imports_point_one_way_down_the_layers():
    bad = []
    for module, targets in own_imports().items():
        here = layer(module)
        for target in targets:
            there = layer(target)
            if here is None or there is None or here == there:
                continue
            if LAYERS[there] >= LAYERS[here]:
                bad.append(f'{module} ({here}) imports {target} ({there})')
    assert bad == []


# The core's rooms, from the bottom: each may import the core's shared modules, its own
# room and the rooms before it in this list; the shared modules import only each other.
CORE_ROOMS = ('surface', 'files', 'step', 'contact', 'statics', 'sim')
CORE_SHARED = {'model', 'springs', 'laws', 'choices', 'errors', 'jit', 'limits', 'user_dirs',
               'local_model'}


def core_room(module):
    """The room of a core module ('' for a shared module), or None outside the core."""
    parts = module.split('.')
    if len(parts) < 3 or parts[1] != 'core':
        return None
    return parts[2] if parts[2] in CORE_ROOMS else ''


def test_the_core_is_shared_modules_and_rooms_each_saying_its_job_and_imports():
    core = os.path.join(PACKAGE, 'core')
    loose = {n[:-3] for n in os.listdir(core) if n.endswith('.py') and n != '__init__.py'}
    folders = {n for n in os.listdir(core) if os.path.isdir(os.path.join(core, n))
               and n != '__pycache__'}
    assert loose == CORE_SHARED and folders == set(CORE_ROOMS)
    for room in CORE_ROOMS:
        doc = ast.get_docstring(ast.parse(open(os.path.join(core, room, '__init__.py'),
                                               encoding='utf-8').read()))
        assert doc and 'May import' in doc, room


def test_the_core_s_rooms_import_only_shared_modules_their_own_and_rooms_below():
    bad = []
    for module, targets in own_imports().items():
        here = core_room(module)
        if here is None:
            continue
        for target in targets:
            there = core_room(target)
            if target == 'hapticsub_ros':     # the package root: its version
                continue
            if there is None:
                bad.append(f'{module} imports {target}, outside the core')
            elif there and (not here or CORE_ROOMS.index(there) > CORE_ROOMS.index(here)):
                bad.append(f'{module} ({here or "shared"}) imports {target} ({there})')
    assert bad == []


def test_no_import_cycle():
    graph = own_imports()
    # A package's __init__ imported on the way to a submodule is not an edge of its own.
    graph = {m: {t for t in ts if t != m.rsplit('.', 1)[0]} for m, ts in graph.items()}
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = 'open'
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 'open':
                cycles.append(' -> '.join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 'done'

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def _ros(name):
    top = name.split('.')[0]
    return top in ('rclpy', 'rcl', 'rosidl_runtime_py') or top.endswith(('_msgs', '_srvs',
                                                                           '_interfaces'))


def test_only_nodes_and_tools_touch_rclpy_or_ros_messages():
    for module, path in modules().items():
        if layer(module) in ('nodes', 'tools'):
            continue
        touched = [n for n in imports(path) if _ros(n)]
        assert touched == [], module


def test_the_package_root_imports_nothing_of_the_package():
    """hapticsub_ros/__init__.py holds the version only, so that any layer may read it."""
    assert own_imports()['hapticsub_ros'] == set()


def _python_files():
    for folder in ('hapticsub_ros', 'benchmarks', 'test'):   # the first holds setup.py, launch/
        for root, _dirs, files in os.walk(os.path.join(ROOT, folder)):
            yield from (os.path.join(root, f) for f in files if f.endswith('.py'))


def test_no_function_is_longer_than_80_lines():
    long = []
    for path in _python_files():
        for node in ast.walk(ast.parse(open(path, encoding='utf-8').read())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_LINES:
                    long.append(f'{os.path.relpath(path, ROOT)}:{node.lineno} {node.name} '
                                f'({length} lines)')
    assert long == []


MAX_NUMBA_PARAMETERS = 8
MAX_MODULE_LINES = 450
MAX_CLASS_LINES = 250


def _package_trees():
    for path in modules().values():
        yield path, ast.parse(open(path, encoding='utf-8').read())


def _is_numba(decorator):
    text = ast.unparse(decorator)
    return text.split('(')[0].split('.')[-1] in ('njit', 'jit', 'generated_jit', 'vectorize')


def test_no_numba_function_takes_more_than_8_parameters():
    """Kernels take a few named structures (core/model.py): inside numba, two swapped
    arrays of one type fail silently."""
    wide = []
    for path, tree in _package_trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and any(map(_is_numba, node.decorator_list)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + \
                    bool(a.vararg) + bool(a.kwarg)
                if count > MAX_NUMBA_PARAMETERS:
                    wide.append(f'{os.path.relpath(path, ROOT)}:{node.lineno} {node.name} '
                                f'({count})')
    assert wide == []


def test_no_package_module_exceeds_450_lines_nor_a_class_250():
    big = []
    for path, tree in _package_trees():
        rel = os.path.relpath(path, ROOT)
        lines = len(open(path, encoding='utf-8').read().splitlines())
        if lines > MAX_MODULE_LINES:
            big.append(f'{rel}: {lines} lines')
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_CLASS_LINES:
                    big.append(f'{rel}:{node.lineno} class {node.name}: {length} lines')
    assert big == []


# A NamedTuple's own methods: underscored so as not to clash with its fields, public.
NAMEDTUPLE_API = {'_replace', '_asdict', '_fields', '_make', '_field_defaults'}


def _own_private_names(tree):
    """The private attribute names a module defines itself: its classes' `_methods`, their
    class-level `_names`, and every `self._name` / `cls._name` it assigns."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    own.add(item.name)
                elif isinstance(item, (ast.Assign, ast.AnnAssign)):
                    targets = item.targets if isinstance(item, ast.Assign) else [item.target]
                    own.update(t.id for t in targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and \
                isinstance(node.value, ast.Name) and node.value.id in ('self', 'cls'):
            own.add(node.attr)
    return {name for name in own if name.startswith('_')}


def private_reaches(source):
    """[(line, 'x._attr'), ...]: each private attribute `source` reads or writes on an
    object other than `self` / `cls` that its own module does not define (a module may
    reach the insides of its own classes' objects, never another module's)."""
    tree = ast.parse(source)
    own = _own_private_names(tree) | NAMEDTUPLE_API
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not node.attr.startswith('_') or \
                node.attr.endswith('__') or node.attr in own:
            continue
        if isinstance(node.value, ast.Name) and node.value.id in ('self', 'cls'):
            continue
        out.append((node.lineno, ast.unparse(node)))
    return out


def test_no_core_object_reaches_into_another_modules_private_attributes():
    """Objects own their state: a core helper gets what it needs as arguments, never
    `sim._key` or `holder._surfaces` of an object another module defines."""
    core = os.path.join(PACKAGE, 'core')
    reached = []
    for path in (p for p in modules().values() if p.startswith(core + os.sep)):
        for line, text in private_reaches(open(path, encoding='utf-8').read()):
            reached.append(f'{os.path.relpath(path, ROOT)}:{line} {text}')
    assert reached == []


def test_the_private_attribute_check_catches_what_it_is_for():
    """Another module's object's private attribute read or written fails; the module's own
    classes' insides, `self`, a NamedTuple's `_replace` and a dunder pass."""
    caught = private_reaches(
        'def f(sim, holder):\n'
        '    key = sim._key\n'
        '    holder._surfaces = {}\n'
        '    return sim.parts._merger\n')
    assert [text for _line, text in caught] == ['sim._key', 'holder._surfaces',
                                                 'sim.parts._merger']
    assert private_reaches(
        'class A:\n'
        '    def __init__(self):\n'
        '        self._cache = None\n'
        '    def _fill(self):\n'
        '        return self._cache\n'
        'def copy(a, model):\n'
        '    b = A()\n'
        '    b._cache = a._cache\n'
        '    b._fill()\n'
        '    return model._replace(x=1), a.__class__\n') == []


HISTORY = re.compile(r'\b(issue|session|stop)s? #?[0-9]+', re.IGNORECASE)


# Where code, data files and their comments live: the Python package, the shipped
# configuration (scenes, tissues, meshes' notes), the tests and the benchmarks.
HISTORY_FOLDERS = (PACKAGE, os.path.join(PACKAGE_DIR, 'config'), os.path.join(ROOT, 'test'),
                   os.path.join(ROOT, 'benchmarks'), os.path.join(ROOT, 'docs'))


def test_the_package_tells_no_history():
    """Comments and docstrings state invariants, units and sources; issues and sessions
    belong in commit messages and notes."""
    told = []
    for folder in HISTORY_FOLDERS:
        for root, _dirs, files in os.walk(folder):
            for name in files:
                if name.endswith(('.py', '.md', '.yaml', '.txt')):
                    path = os.path.join(root, name)
                    for k, line in enumerate(open(path, encoding='utf-8'), 1):
                        if HISTORY.search(line):
                            told.append(f'{os.path.relpath(path, ROOT)}:{k}: {line.strip()}')
    assert told == []


def _private(name):
    return name.startswith('_') and not name.startswith('__')


def _foreign(module):
    """True for a module whose private names are its own: the package's and numba's."""
    return module.split('.')[0] in ('hapticsub_ros', 'numba')


def _is_module(dotted):
    if dotted in modules():
        return True
    if dotted.split('.')[0] != 'numba':
        return False
    import importlib.util
    try:
        return importlib.util.find_spec(dotted) is not None
    except (ImportError, ValueError):
        return False


def _dotted(node):
    """'a.b.c' of a Name or a chain of Attributes on one, else None."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return '.'.join([node.id] + parts[::-1]) if isinstance(node, ast.Name) else None


def private_uses(path, own=None):
    """'line: what' of each private name (one leading underscore) of another module of the
    package or of numba that `path` uses: `from m import _x`, a private module
    (`from numba._m import x`, `import m._x`), or `m._x` where `m` names a module."""
    tree = ast.parse(open(path, encoding='utf-8').read())
    bound, uses = {}, []   # name in this file -> the module it is
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _foreign(a.name):
                    if any(map(_private, a.name.split('.'))):
                        uses.append(f'{node.lineno}: import {a.name}')
                    bound[a.asname or a.name.split('.')[0]] = a.name if a.asname else \
                        a.name.split('.')[0]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module and \
                _foreign(node.module) and node.module != own:
            if any(map(_private, node.module.split('.'))):
                uses.append(f'{node.lineno}: from {node.module} import ...')
            for a in node.names:
                if _private(a.name):
                    uses.append(f'{node.lineno}: from {node.module} import {a.name}')
                elif _is_module(f'{node.module}.{a.name}'):
                    bound[a.asname or a.name] = f'{node.module}.{a.name}'
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            base = _dotted(node.value)
            if base is None or base.split('.')[0] not in bound:
                continue
            head, _, rest = base.partition('.')
            module = bound[head] + ('.' + rest if rest else '')
            if module != own and _is_module(module):
                uses.append(f'{node.lineno}: {module}.{node.attr}')
    return uses


# numba 0.68.1 has no public API for the C type fingerprint its dispatcher keys its cache
# on; core/model.fast keys its fast path on it, because the public numba.typeof is the
# Python-level typing (about 1 us for five arrays) that the fast path exists to skip.
PRIVATE_USES_KEPT = {('hapticsub_ros/hapticsub_ros/core/model.py',
                      'from numba._dispatcher import ...')}


def test_no_module_uses_a_private_name_of_another():
    """A name with a leading underscore is its module's own: what another module, a test
    or a benchmark needs is public where it is defined (the one exception, kept above, is
    still needed)."""
    found, kept = [], set()
    by_path = {p: m for m, p in modules().items()}
    for path in _python_files():
        rel = os.path.relpath(path, ROOT)
        for use in private_uses(path, own=by_path.get(path)):
            what = use.split(': ', 1)[1]
            if (rel, what) in PRIVATE_USES_KEPT:
                kept.add((rel, what))
            else:
                found.append(f'{rel}:{use}')
    assert found == []
    assert kept == PRIVATE_USES_KEPT


def test_the_private_name_check_catches_what_it_is_for(tmp_path):
    """Each form of a private use is found; public names and a module's own are not."""
    sample = tmp_path / 'sample.py'
    sample.write_text('from hapticsub_ros.core.files.lut import interp, _hidden\n'
                      'from hapticsub_ros.core.files import config\n'
                      'import hapticsub_ros.nodes.runner as runner\n'
                      'import numba\n'
                      'from numba._dispatcher import compute_fingerprint\n'
                      'config._x, runner._y, numba._z, config.load_scene, obj._own\n')
    uses = [u.split(': ', 1)[1] for u in private_uses(str(sample))]
    assert uses == ['from hapticsub_ros.core.files.lut import _hidden',
                    'from numba._dispatcher import ...',
                    'hapticsub_ros.core.files.config._x', 'hapticsub_ros.nodes.runner._y',
                    'numba._z']


def test_no_test_module_imports_benchmarks():
    """benchmarks/ holds timing scripts only: what tests need lives in the package or in
    test support."""
    bad = []
    for name in sorted(os.listdir(os.path.join(ROOT, 'test'))):
        if name.endswith('.py'):
            path = os.path.join(ROOT, 'test', name)
            bad += [f'{name}: {n}' for n in imports(path) if n.split('.')[0] == 'benchmarks']
    assert bad == []


# -- cited paths ---------------------------------------------------------------------------
# A path is a token with a slash whose first part is a folder of the repository (or of the
# package, cited from inside it), a bare file name (*.md, *.py), or a dotted module path
# (hapticsub_ros.core.surface.mesh). Placeholders (<tissue>, {name}, NAME, *) are patterns, not
# paths; `pkg/msg/Type` is an interface name. `core/local_model.Passivity` and
# `hapticsub_ros.core.surface.mesh.icosphere` cite a module and a name defined in it;
# `test/test_x.py::test_y` a test in a file. Paths resolve against the files git tracks
# (what a clean clone has), from the workspace, the citing file's folder, either package's
# folder or the Python package.
FOLDERS = {'hapticsub_ros', 'hapticsub_interfaces', 'docs', 'config', 'bags', 'test', 'benchmarks', 'launch', 'msg',
           'resource', 'core', 'devices', 'nodes', 'recording', 'calibration', 'tools'}
TOKEN = re.compile(r'(?<![\w/.$<{*-])((?:\.\./|\./)*[A-Za-z_][\w.-]*(?:/[\w.<>{}*-]+)+/?'
                   r'(?:::\w+)?|[A-Za-z_][\w-]*\.(?:md|py)(?:::\w+)?'
                   r'|hapticsub_ros(?:\.\w+)+)(?![\w/])')
GENERATED = {'summary.md'}   # written by the demo and the calibration report, not shipped
INTERFACE = re.compile(r'^\w+/(msg|srv|action)/\w+$')
OWN_INTERFACE = re.compile(r'^hapticsub_interfaces/(?:msg/)?(\w+)$')   # must be a .msg here
OUTSIDE = ('DESIGN.md', 'MEASURED.md')   # the project's notes outside the repository


@functools.lru_cache(maxsize=None)
def tracked():
    """The repository's files and folders (relative paths) as a clean clone has them."""
    import subprocess
    try:
        out = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                             check=True, timeout=60).stdout.split()
    except (OSError, subprocess.CalledProcessError):   # not a git checkout: every file
        out = [os.path.relpath(os.path.join(r, f), ROOT) for r, _d, fs in os.walk(ROOT)
               if '.git' not in r and '.venv' not in r for f in fs]
    return frozenset(out) | {d for f in out for d in _parents(f)}


@functools.lru_cache(maxsize=None)
def _basenames(files):
    return frozenset(os.path.basename(f) for f in files)


def _parents(path):
    while os.path.dirname(path):
        path = os.path.dirname(path)
        yield path


def _documents():
    for rel in sorted(tracked()):
        name = os.path.basename(rel)
        if name in ('metadata.yaml', os.path.basename(__file__)) or not (
                rel.endswith(('.py', '.md', '.yaml', '.msg', '.cfg', '.xml', '.ini', '.txt'))
                or rel in ('run', '.ci/run')):
            continue
        if os.path.isfile(os.path.join(ROOT, rel)):
            yield os.path.join(ROOT, rel)


def _defines(module_path, name):
    """True when `name` is defined anywhere in the module (a def, class or assignment)."""
    tree = ast.parse(open(module_path, encoding='utf-8').read())
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)) and \
                node.name == name:
            return True
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                return True
        if isinstance(node, (ast.ImportFrom, ast.Import)) and any(
                (a.asname or a.name) == name for a in node.names):
            return True
    return False


def _resolves(token, where, files):
    token, _, test = token.partition('::')
    if token.startswith('hapticsub_ros.'):
        parts = token.split('.')
        for k in range(len(parts), 0, -1):   # the longest prefix that is a module
            rel = '/'.join(parts[:k])
            for candidate in (f'hapticsub_ros/{rel}.py', f'hapticsub_ros/{rel}/__init__.py'):
                if candidate in files:
                    rest = parts[k:]
                    return not rest or rest[0].startswith('__') or _defines(
                        os.path.join(ROOT, candidate), rest[0])
        return False
    if '/' not in token:
        return token in _basenames(files) or token in GENERATED
    own = OWN_INTERFACE.match(token)
    if own:
        return f'hapticsub_interfaces/msg/{own.group(1)}.msg' in files
    if INTERFACE.match(token):
        return True
    here = os.path.relpath(os.path.dirname(where), ROOT)
    for base in ('', here, 'hapticsub_ros', 'hapticsub_ros/hapticsub_ros',
                 'hapticsub_interfaces'):
        rel = os.path.normpath(os.path.join(base, token))
        if rel in files:
            return not test or _defines(os.path.join(ROOT, rel), test)
        head, dot, attr = rel.rpartition('.')
        if dot and attr.isidentifier() and head + '.py' in files:   # module.Name
            return _defines(os.path.join(ROOT, head + '.py'), attr)
    return False


def cited_paths():
    """(file, line, token) of every path-like citation in code and docs."""
    for path in _documents():
        text = open(path, encoding='utf-8', errors='replace').read()
        for match in TOKEN.finditer(text):
            token = match.group(1).rstrip('.')
            first = token.lstrip('./').split('/')[0]
            if ('/' in token and first not in FOLDERS) or re.search(r'[<>{}*$]|\bNAME\b',
                                                                     token):
                continue
            yield path, text.count('\n', 0, match.start()) + 1, token


def test_every_path_cited_in_code_and_docs_exists():
    files = tracked()
    missing = [f'{os.path.relpath(p, ROOT)}:{line}: {token}'
               for p, line, token in cited_paths() if not _resolves(token, p, files)]
    assert missing == []


@pytest.mark.parametrize('name', OUTSIDE)
def test_no_citation_of_a_page_outside_the_repository(name):
    """The project's design and measurement notes live outside the repository: code and
    docs name the fact, or a path of the repository, instead."""
    cited = [os.path.relpath(p, ROOT) for p in _documents()
             if name in open(p, encoding='utf-8', errors='replace').read()]
    assert cited == []


def test_the_path_check_catches_what_it_is_for():
    """A stale citation of each form fails the check; the live ones pass."""
    files = tracked()
    where = os.path.join(ROOT, 'README.md')
    for stale in ('hapticsub_ros/session.py', 'hapticsub_ros.session', 'docs/nope.md',
                  'core/springs.no_such_kernel', 'hapticsub_ros.core.surface.mesh.no_such_function',
                  'test/test_layout.py::test_no_such_test', 'calibration_job.py',
                  'hapticsub_interfaces/msg/NoSuchMessage', 'hapticsub_interfaces/Nope'):
        assert not _resolves(stale, where, files), stale
    for live in ('hapticsub_ros/recording/session.py', 'hapticsub_ros.core.surface.mesh.icosphere',
                 'core/springs.spring_terms', 'test/test_layout.py::test_no_import_cycle',
                 'numpy_baseline.py', 'hapticsub_interfaces/msg/HapticFrame',
                 'hapticsub_interfaces/LocalForceModel', 'std_msgs/msg/Header'):
        assert _resolves(live, where, files), live


def test_the_public_api_keeps_its_names_and_signatures():
    """The names the README's Python API lists, importable with the parameters it gives."""
    import inspect

    import numpy as np

    from hapticsub_ros.core.step.integrators import Stepper
    from hapticsub_ros.core.surface.mesh import edges_of, flat_patch, icosphere, make_mesh
    from hapticsub_ros.core.surface.subdivision import loop_subdivide
    params = inspect.signature(Stepper).parameters
    assert list(params)[:2] == ['mesh', 'h']
    assert {'method', 'cg_tol', 'cg_force_tol', 'cg_max_iter', 'active_tol'} <= set(params)
    v, f = icosphere(1, 0.1)
    mesh = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=1e-2)
    stepper = Stepper(mesh, 1e-3, method='implicit', cg_tol=1e-8, cg_force_tol=1e-9,
                      cg_max_iter=50, active_tol=None)
    force = stepper.step(0, mesh.node_rest[0] * 0.99)
    assert force.shape == (3,) and isinstance(stepper.last_cg_iterations, int)
    from hapticsub_ros.core.sim.simulator import Simulator, build_simulator
    assert 'tool_radius' in inspect.signature(build_simulator).parameters
    assert 'tool_radius' in inspect.signature(Simulator).parameters
    assert callable(Simulator.positions)
    v2, f2 = loop_subdivide(*flat_patch(2, 0.03))
    assert len(f2) == 4 * len(flat_patch(2, 0.03)[1]) and len(edges_of(f2)) > 0
    assert np.isfinite(v2).all()


@pytest.mark.parametrize('entry, module, cls', [
    ('device_driver', 'driver_node', 'DeviceDriver'),
    ('simulation', 'simulation_node', 'Simulation'),
    ('calibration', 'calibration_node', 'Calibration')])
def test_node_entry_points_are_thin_and_their_classes_live_at_module_level(entry, module,
                                                                           cls):
    """`nodes/<entry>.py` (the console script) imports no rclpy, so `--help` never starts
    ROS; the node class is a module-level class of its own small file."""
    import subprocess
    import sys
    code = (f'import sys, hapticsub_ros.nodes.{entry} as m; '
            "assert 'rclpy' not in sys.modules, 'rclpy imported'; "
            f'import hapticsub_ros.nodes.{module} as n, rclpy.node; '
            f'assert issubclass(n.{cls}, rclpy.node.Node)')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    tree = ast.parse(open(os.path.join(PACKAGE, 'nodes', f'{module}.py')).read())
    assert cls in [n.name for n in tree.body if isinstance(n, ast.ClassDef)]
