"""Scene files: the shipped ones load; malformed ones name the file and key."""
import numpy as np
import pytest

from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue, resolve
from hapticsub_ros.core.sim.simulator import build_simulator


@pytest.mark.parametrize('name', ['flat_patch', 'hemisphere', 'organ_cap', 'haptics_only'])
def test_shipped_scene_builds_its_mesh_in_stylus_base(name):
    scene = load_scene(name)
    mesh = scene.build_mesh(load_tissue(scene.tissue))
    np.testing.assert_allclose(mesh.node_rest[scene.contact_node], 0.0, atol=1e-15)
    assert mesh.vertex_normals()[scene.contact_node] == pytest.approx([0, 0, 1])


def test_scene_origin_shifts_the_mesh(tmp_path):
    path = tmp_path / 's.yaml'
    path.write_text('scene:\n  geometry: {type: flat_patch, rings: 2}\n  tissue: paper_default\n'
                    '  origin: [0.1, 0.0, -0.2]\n')
    mesh = load_scene(str(path)).build_mesh(load_tissue('paper_default'))
    np.testing.assert_allclose(mesh.node_rest[0], [0.1, 0.0, -0.2])


def test_keys_of_older_scene_files_still_load_and_are_not_kept(tmp_path):
    """outputs.haptic, outputs.record and device.backend were validated and never read;
    files that carry them (every recorded bag embeds its scene file) still load, and the
    Scene holds only what the package reads."""
    path = tmp_path / 's.yaml'
    path.write_text('scene:\n  geometry: {type: flat_patch, rings: 2}\n  tissue: paper_default\n'
                    '  outputs: {haptic: true, mesh: false, record: false}\n'
                    '  device: {backend: scripted, trajectory: sweep}\n')
    scene = load_scene(str(path))
    assert scene.outputs == {'mesh': False}
    assert scene.device == {'trajectory': 'sweep'}
    assert scene.contact == 'node'   # a file without the key: the nodal contact it had


def test_the_shipped_scenes_hold_the_point_under_the_tip():
    for name in ('flat_patch', 'hemisphere', 'organ_cap', 'haptics_only'):
        assert load_scene(name).contact == 'point'


BAD_SCENES = {
    'no geometry': ('scene:\n  tissue: paper_default\n', "'scene.geometry' is missing"),
    'bad type': ('scene:\n  geometry: {type: torus}\n  tissue: x\n', "'scene.geometry.type'"),
    'bad rings': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n  rings: 9\n',
                  "'scene.rings' must be in 0..4"),
    'bad integrator': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n'
                       '  integrator: rk4\n', "'scene.integrator'"),
    'bad contact': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n'
                    '  contact: triangle\n', "'scene.contact' must be one of"),
    'bad step': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n  time_step: 1.0\n',
                 "'scene.time_step' must be in"),
    'bad output': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n'
                   '  outputs: {sound: true}\n', "'scene.outputs.sound' is unknown"),
    'negative size': ('scene:\n  geometry: {type: flat_patch, element_size: -1.0}\n'
                      '  tissue: x\n', "'scene.geometry.element_size' must be > 0"),
    'not yaml': ('scene: [unclosed\n', 'not valid YAML'),
    'bad samples': ('scene:\n  geometry: {type: flat_patch}\n  tissue: x\n'
                    '  calibration_samples: 0\n', "'scene.calibration_samples' must be in"),
}


@pytest.mark.parametrize('case', sorted(BAD_SCENES))
def test_malformed_scene_names_file_and_key(tmp_path, case):
    text, message = BAD_SCENES[case]
    path = tmp_path / 'scene.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scene(str(path))
    assert str(path) in str(err.value) and message in str(err.value)


def test_missing_table_for_scene_names_tissue_file_and_key(tmp_path):
    path = tmp_path / 'other.yaml'
    path.write_text('scene:\n  name: other\n  geometry: {type: flat_patch, rings: 2}\n'
                    '  tissue: paper_default\n')
    scene = load_scene(str(path))
    with pytest.raises(ConfigError) as err:
        build_simulator(scene, load_tissue('paper_default'))
    assert "key 'lut.other' is missing" in str(err.value)
    assert resolve('tissue', 'paper_default') in str(err.value)


def test_unknown_names_are_reported_with_the_path_looked_at():
    with pytest.raises(ConfigError, match='no such scene file'):
        load_scene('no_such_scene')
