"""Tissues across the range the package must handle, as files, for the tissue-range
benchmark (benchmarks/bench_tissue_range.py) and its test (test/test_tissue_range.py).

Each case changes one thing from the paper's constants (Kh = Km = 60 N/m, m = 1 g,
L = 30 mm): the ratio Km / Kh from 1e-3 to 1e3, the stiffness up to 1e5 N/m, the node mass
from 1e-6 to 1 kg, the element size from 1 mm to 100 mm. Damping keeps the paper
default's ratio to sqrt(Kh m) (0.2 N s/m at 60 N/m and 1 g).
"""
import math
import os

from hapticsub_ros.core.files.atomic_files import write_yaml

BASE = dict(home_stiffness=60.0, mesh_stiffness=60.0, node_mass=1e-3, element_size=0.03)
CASES = {
    'paper_default': {},
    'km_over_kh_1e-3': dict(home_stiffness=1000.0, mesh_stiffness=1.0),
    'km_over_kh_1e3': dict(home_stiffness=1.0, mesh_stiffness=1000.0),
    'stiff_1e5': dict(home_stiffness=1e5, mesh_stiffness=1e5),
    'mass_1e-6': dict(node_mass=1e-6),
    'mass_1': dict(node_mass=1.0),
    'element_1mm': dict(element_size=0.001),
    'element_100mm': dict(element_size=0.1),
}


def constants(case):
    """The case's Kh, Km [N/m], m [kg], L [m] and damping D [N s/m]."""
    c = dict(BASE, **CASES[case])
    c['damping'] = 0.2 * math.sqrt(c['home_stiffness'] * c['node_mass'] / (60.0 * 1e-3))
    return c


def write_case(folder, case, *, patch_rings=6, rings=2, samples=4):
    """Write the case's tissue and scene files into `folder`; return (tissue, scene) paths.

    The scene is the flat patch of `patch_rings` rings at the case's element size, pressed
    at the centre to x / L = 0.5 with `rings`-ring subdivision.
    """
    c = constants(case)
    os.makedirs(folder, exist_ok=True)
    tissue = os.path.join(folder, f'{case}.yaml')
    scene = os.path.join(folder, f'{case}_patch.yaml')
    write_yaml(tissue, {'/**': {'ros__parameters': {'tissue': {
        'name': case, 'description': f'tissue-range case {case}',
        'home_stiffness': c['home_stiffness'], 'mesh_stiffness': c['mesh_stiffness'],
        'node_mass': c['node_mass'], 'damping': c['damping']}}}})
    write_yaml(scene, {'scene': {
            'name': f'{case}_patch',
            'geometry': {'type': 'flat_patch', 'rings': patch_rings,
                         'element_size': c['element_size']},
            'tissue': tissue, 'contact_node': 0, 'calibration_samples': samples,
            'rings': rings, 'integrator': 'auto', 'time_step': 0.001,
        'device': {'backend': 'scripted', 'trajectory': 'press',
                   'depth': 0.5 * c['element_size']}}})
    return tissue, scene
