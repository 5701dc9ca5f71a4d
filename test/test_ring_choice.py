"""Rings chosen from depth (`rings: auto`, core/sim/ring_choice.py): the count rises with the
contact's reach, falls with hysteresis, and a change of count keeps the force."""
import numpy as np
import pytest

from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.sim.ring_choice import AUTO, HYSTERESIS, RISE, RingChooser
from hapticsub_ros.core.sim.simulator import build_simulator


def test_the_count_rises_with_the_reach_and_falls_only_past_the_hysteresis():
    chooser = RingChooser()
    assert [chooser.choose(x) for x in (0.0, 0.29, 0.3, 0.59, 0.6, 1.0)] == [1, 1, 2, 2, 3, 3]
    assert chooser.choose(RISE[1] - 0.5 * HYSTERESIS) == 3      # held near the threshold
    assert chooser.choose(RISE[1] - 1.5 * HYSTERESIS) == 2
    assert chooser.choose(RISE[0] - 0.5 * HYSTERESIS) == 2
    assert chooser.choose(0.0) == 1
    chooser.choose(0.8)
    chooser.reset()                                             # a new contact starts afresh
    assert chooser.choose(0.1) == 1
    # A ball's radius counts in the reach: R = L/2 starts at 2 rings.
    assert RingChooser(0.5).choose(0.0) == 2 and RingChooser(0.5).choose(0.1) == 3


@pytest.fixture(scope='module')
def flat():
    scene = load_scene('flat_patch')
    return scene, load_tissue(scene.tissue)


def _press(sim, radius=0.0, depth=0.9 * 0.03, n=3000):
    """Forces [N] and ring counts of a press to `depth` and back, over 2n steps, a little
    off the contact node."""
    path = [np.array([0.002, 0.001, radius - depth * min(1.0, 2 * k / n)]) for k in range(n)]
    path += [np.array([0.002, 0.001, radius - depth * (1 - k / n)]) for k in range(n)]
    forces, rings = [], []
    for p in path:
        forces.append(np.linalg.norm(sim.step(p)))
        rings.append(sim.info.rings)
    return np.array(forces), np.array(rings)


@pytest.mark.parametrize('ratio', [0.0, 0.5])
def test_a_change_of_ring_count_is_a_switch_without_a_force_step(flat, ratio):
    """Pressed to 0.9 L and back: the point takes 1, 2, 3 rings and back down, the ball of
    R = L/2 2 and 3; each switch is a state transfer whose 1 ms force step is no larger than
    the ramp's own next to it (and below 1% of the force); at every step the force is the
    fixed count's within 0.5%."""
    scene, tissue = flat
    radius = ratio * 0.03
    auto = build_simulator(scene, tissue, rings='auto', tool_radius=radius)
    assert auto.rings == AUTO
    forces, rings = _press(auto, radius)
    counts = [int(k) for k, _ in zip(*np.unique(rings[rings > 0], return_index=True))]
    assert counts == ([1, 2, 3] if ratio == 0 else [2, 3])
    switches = np.flatnonzero((np.diff(rings) != 0) & (rings[:-1] > 0) & (rings[1:] > 0))
    assert len(switches) == (4 if ratio == 0 else 2)
    for i in switches:
        step = abs(forces[i + 1] - forces[i])
        assert step <= 1.5 * abs(forces[i] - forces[i - 1]) + 1e-6 and step < 0.01 * forces[i]
    assert auto.counters.subdivisions >= 1 + len(switches)
    auto.step(np.array([0.002, 0.001, radius - 0.9 * 0.03]))    # deep: 3 rings
    auto.reset()                 # the next contact starts from its own reach, not from 3
    assert auto.instruments[0].chooser.rings == 0
    for k in set(counts):
        fixed, _ = _press(build_simulator(scene, tissue, rings=k, tool_radius=radius), radius)
        held = (rings == k) & (fixed > 0.05)
        assert held.any()
        np.testing.assert_allclose(forces[held], fixed[held], rtol=0.005)


def test_a_scene_says_auto_and_a_bad_value_is_named(tmp_path):
    path = tmp_path / 'auto.yaml'
    for value, ok in (('auto', True), ('many', False), ('5', False)):
        path.write_text('scene:\n  geometry: {type: flat_patch}\n  tissue: paper_default\n'
                        f'  rings: {value}\n')
        if ok:
            assert load_scene(str(path)).rings == AUTO
        else:
            with pytest.raises(ConfigError, match=f"{path}: key 'scene.rings'"):
                load_scene(str(path))


def test_an_auto_session_records_its_setting_and_replays(tmp_path):
    """`make-session` on a scene with `rings: auto`: the bag records the setting (not the
    count of its last step) and `replay --check` rebuilds it."""
    from hapticsub_ros.devices.scripted import ScriptedStylus
    from hapticsub_ros.recording.bags import read_frames
    from hapticsub_ros.recording.session import make_session, replay
    scene = tmp_path / 'auto.yaml'
    scene.write_text(open(load_scene('flat_patch').path).read().replace(
        'rings: 2                         # 2-ring', 'rings: auto  #'))
    assert load_scene(str(scene)).rings == AUTO
    stylus = ScriptedStylus.for_scene(str(scene), trajectory='press', depth=0.025,
                                      ramp_s=0.6, hold_s=0.2)
    make_session(str(tmp_path / 'bag'), str(scene), stylus)
    frames = read_frames(str(tmp_path / 'bag'))
    assert set(np.unique(frames['rings'])) >= {1, 2, 3}
    result = replay(str(tmp_path / 'bag'))
    assert result['first_bad'] is None and result['max_error'] == 0.0
