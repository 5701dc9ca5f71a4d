"""The ball-tipped tool (core/contact/ball.py): the step's per-node sliding constraint, and the
settled press of the coarse mesh against an independent static solve written here."""
import numpy as np
import pytest

from hapticsub_ros.core.contact.ball import check_radius
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh
from hapticsub_ros.core.model import GOAL, PUSH, ball_held
from hapticsub_ros.core.sim.simulator import Simulator


def static_ball_press(mesh, centre, radius, start):
    """The coarse mesh's static equilibrium with the ball at `centre`: the springs' energy
    sum Kh/2 |x - x0|^2 + sum Km/2 (l - r)^2 minimised with every node kept out of the ball
    by a penalty kappa/2 (R - |x - c|)^2, by damped Newton steps on the dense Hessian (its
    indefinite parts clamped, as a compressed spring's transverse term and the penalty's
    curvature: a descent direction still, and the gradient is exact). The ball comes down
    from `start` in four stages (no node is ever deep inside, where the penalty's direction
    is undefined), then kappa is raised from 1e4 to 1e8 N/m (a node then lies about 0.01 um
    inside); returns (positions, force on the ball [N])."""
    x0, edges = mesh.node_rest, mesh.edge_nodes
    kh, km, rest = mesh.node_kh, mesh.edge_km, mesh.edge_rest_length
    n = len(x0)

    def energy_grad(x, c, kappa):
        grad = kh[:, None] * (x - x0)
        energy = 0.5 * float(np.sum(kh * np.sum((x - x0) ** 2, axis=1)))
        d = x[edges[:, 1]] - x[edges[:, 0]]
        length = np.linalg.norm(d, axis=1)
        energy += 0.5 * float(np.sum(km * (length - rest) ** 2))
        pull = (km * (length - rest) / length)[:, None] * d
        np.add.at(grad, edges[:, 0], -pull)
        np.add.at(grad, edges[:, 1], pull)
        off = x - c
        dist = np.linalg.norm(off, axis=1)
        gap = np.maximum(0.0, radius - dist)
        energy += 0.5 * kappa * float(np.sum(gap ** 2))
        grad -= (kappa * gap / dist)[:, None] * off
        return energy, grad, off / dist[:, None], gap

    def hessian(x, unit, gap, kappa):
        hess = np.zeros((n, n, 3, 3))
        inside = (gap > 0.0)[:, None, None] * kappa * np.einsum('ia,ib->iab', unit, unit)
        hess[np.arange(n), np.arange(n)] += kh[:, None, None] * np.eye(3) + inside
        i, j = edges[:, 0], edges[:, 1]
        d = x[j] - x[i]
        length = np.linalg.norm(d, axis=1)
        u = d / length[:, None]
        block = km[:, None, None] * (np.maximum(0.0, 1.0 - rest / length)[:, None, None] *
                                     np.eye(3) + (rest / length)[:, None, None] *
                                     np.einsum('ea,eb->eab', u, u))
        np.add.at(hess, (i, i), block)
        np.add.at(hess, (j, j), block)
        np.add.at(hess, (i, j), -block)
        np.add.at(hess, (j, i), -block)
        return hess.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)

    x = x0.copy()
    final = np.asarray(centre, dtype=np.float64)
    stages = [(start + (final - start) * t, 1e4, 1e-4) for t in (0.25, 0.5, 0.75)]
    stages += [(final, k, 1e-4) for k in (1e4, 1e5, 1e6, 1e7)] + [(final, 1e8, 1e-8)]
    for c, kappa, tol in stages:          # tol: the largest force left unbalanced [N]
        for _ in range(100):
            energy, grad, unit, gap = energy_grad(x, c, kappa)
            if np.abs(grad).max() < tol:
                break
            step = -np.linalg.solve(hessian(x, unit, gap, kappa), grad.ravel()).reshape(n, 3)
            t = 1.0
            while energy_grad(x + t * step, c, kappa)[0] > energy and t > 1e-3:
                t *= 0.5
            x = x + t * step
    _, _, unit, gap = energy_grad(x, final, kappa)
    return x, -np.sum((kappa * gap)[:, None] * unit, axis=0)


def settle(sim, centre_at, steps=1500, ramp=600):
    """Press along the ramp to `centre_at(1)` and hold; the last force [N]."""
    for k in range(steps):
        force = sim.step(centre_at(min(1.0, (k + 1) / ramp)))
    return force


@pytest.fixture(scope='module')
def patch():
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    return scene, tissue, scene.build_mesh(tissue)


@pytest.mark.parametrize('ratio, depth, shift', [(0.5, 0.015, (0.0, 0.0)),
                                                 (1.0, 0.02, (0.2, 0.1)),
                                                 (1.5, 0.025, (0.0, 0.0))])
@pytest.mark.parametrize('method', ['implicit', 'symplectic'])
def test_a_settled_ball_press_is_the_independent_static_solve(patch, ratio, depth, shift,
                                                              method):
    """R/L = 0.5, 1 (off the node) and 1.5 pressed 15-25 mm into the coarse flat patch and
    held: the force within 1% of the static solve above, no node inside the ball by more
    than 0.1 mm, and the force on the ball equal to the home springs' total (the mesh
    springs' forces cancel: the balance of the whole mesh)."""
    scene, tissue, coarse = patch
    L = coarse.element_size()
    radius = ratio * L
    s = coarse.node_rest[scene.contact_node]
    bottom = s + np.array([shift[0] * L, shift[1] * L, -depth])
    centre = bottom + np.array([0.0, 0.0, radius])
    sim = Simulator(scene.build_mesh(tissue), rings=0, method=method, tool_radius=radius)
    above = centre + np.array([0.0, 0.0, 2e-3])
    force = settle(sim, lambda t: above + (centre - above) * t)
    x, expected = static_ball_press(coarse, centre, radius, above)
    assert np.linalg.norm(force - expected) <= 0.01 * np.linalg.norm(expected), \
        (force, expected)
    pos = sim.positions()
    inside = radius - np.linalg.norm(pos - centre, axis=1)
    assert inside.max() <= 1e-4
    home = np.sum(coarse.node_kh[:, None] * (pos - coarse.node_rest), axis=0)
    np.testing.assert_allclose(force, -home, atol=1e-3 * np.linalg.norm(force))
    touching = int(np.sum(inside > -1e-6))
    assert touching >= (3 if ratio > 1 else 1)
    assert np.abs(pos - x).max() < 5e-4


def test_the_ball_holds_a_node_on_its_plane_and_lets_it_slide():
    """One step of the ball's held set: the node lands on its plane n . x = goal, and its
    motion along the plane is the springs' (not held back): its tangential velocity equals
    that of the same step with the node free, to first order."""
    v, f = flat_patch(2, 0.03)
    mesh = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2)
    mesh.node_pos[0] += [0.002, 0.0, -0.004]        # displaced: its springs pull it back
    stepper = Stepper(mesh, 1e-3, method='implicit')
    held = ball_held(1)
    held.nodes[0] = 0
    held.planes[0, :3] = [0.0, 0.0, -1.0]           # the ball above, its plane at z = -5 mm
    held.planes[0, GOAL] = 0.005
    force = stepper.hold(held)
    assert mesh.node_pos[0, 2] == pytest.approx(-0.005, abs=1e-12)
    assert mesh.node_vel[0, 0] < 0.0                # sliding back towards rest in x
    assert force[2] > 0.0 and force[0] == force[1] == 0.0   # only the normal part
    assert held.planes[0, PUSH] == pytest.approx(force[2])


def test_a_node_that_would_pull_the_ball_is_released():
    """The ball lifted off quickly: the nodes stop pushing and the held set empties; the
    force is never a pull."""
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    sim = Simulator(scene.build_mesh(tissue), rings=0, method='implicit', tool_radius=0.03)
    s = sim.coarse.node_rest[0]
    centre = s + np.array([0.0, 0.0, 0.03 - 0.01])
    settle(sim, lambda t: centre + np.array([0.0, 0.0, 0.002 * (1 - t)]), steps=600)
    for k in range(200):     # up 0.1 mm a step, faster than the tissue relaxes
        force = sim.step(centre + np.array([0.0, 0.0, 1e-4 * (k + 1)]))
        assert force[2] >= 0.0
    assert force[2] == 0.0 and sim.contact < 0


@pytest.mark.parametrize('bad', [-0.001, float('nan'), float('inf'), 'big'])
def test_a_bad_radius_is_one_line_naming_the_key(bad):
    with pytest.raises(InputError, match='tool.radius'):
        check_radius(bad)
    v, f = flat_patch(2, 0.03)
    mesh = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2)
    with pytest.raises(InputError, match='tool.radius'):
        Simulator(mesh, rings=0, tool_radius=bad)


def test_a_ball_sliding_over_the_nodes_keeps_its_held_set_when_the_contact_moves(patch):
    """Pressed 20 mm and slid 90 mm across the coarse flat patch: the contact moves from node
    to node, and what the ball holds goes on (the set is forgotten only when the contact
    ends): no 1 ms force step above 1% of the force."""
    scene, tissue, _coarse = patch
    radius = 0.03
    sim = Simulator(scene.build_mesh(tissue), rings=0, method='implicit', tool_radius=radius)
    forces, nodes = [], []
    for k in range(3000):
        x = -0.045 + 0.09 * max(0.0, (k - 1000) / 2000)
        forces.append(np.linalg.norm(sim.step(np.array([x, 0.0, radius - 0.02 * min(1.0,
                                                                                  k / 500)]))))
        nodes.append(sim.contact)
    forces = np.array(forces[1000:])
    assert len(set(nodes[1000:])) >= 3                # it moved at least twice
    assert np.abs(np.diff(forces)).max() <= 0.01 * forces.min()


def test_a_ball_without_a_calibrated_table_is_refused_at_start_with_the_command(tmp_path):
    """A ball with subdivision runs only on a table calibrated for it: a tissue without
    ball tables, or a radius beyond the largest calibrated one, is refused at start with
    the command that makes the table (never run uncalibrated in silence); the scene key is
    read and a bad one named."""
    from hapticsub_ros.core.files.config import ConfigError
    from hapticsub_ros.core.sim.simulator import build_simulator
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    L = scene.build_mesh(tissue).element_size()
    assert build_simulator(scene, tissue, tool_radius=0.5 * L).tool_radius == 0.5 * L
    with pytest.raises(ConfigError, match=r"key 'ball.radius_over_l'.*R/L = 1.6 \(calibrated "
                                          r"for R/L = 0.3333, 0.5, 0.6667, 1, 1.5\); make it "
                                          r"with: hapticsub calibrate --tissue .* --scene .* "
                                          r"--tool-radius .*1.5L 0.048$"):
        build_simulator(scene, tissue, tool_radius=1.6 * L)
    import dataclasses
    from hapticsub_ros.core.files.tissue_files import lut_to_document, write_tissue
    bare = tmp_path / 'no_ball.yaml'     # the tissue without its ball tables
    write_tissue(str(bare), tissue, {name: lut_to_document(dataclasses.replace(
        t, by_radius={}, ball_inputs={})) for name, t in tissue.lut.items()})
    with pytest.raises(ConfigError, match=r"none calibrated\); make it with: hapticsub "
                                          r"calibrate .*no_ball.yaml.*--tool-radius 0.015$"):
        build_simulator(scene, load_tissue(str(bare)), tool_radius=0.5 * L)
    assert build_simulator(scene, tissue, rings=0, tool_radius=0.01).tool_radius == 0.01
    with pytest.raises(ConfigError, match="'scene.tool.radius'.*larger than half"):
        build_simulator(scene, tissue, rings=0, tool_radius=0.2)   # the patch is 0.36 m
    path = tmp_path / 'ball.yaml'
    for tool, ok in (('{radius: 0.01}', True), ('{radius: -0.01}', False),
                     ('{radius: .nan}', False), ('{size: 0.01}', False)):
        path.write_text('scene:\n  geometry: {type: flat_patch}\n  tissue: paper_default\n'
                        f'  rings: 0\n  tool: {tool}\n')
        if ok:
            assert load_scene(str(path)).tool_radius == 0.01
        else:
            with pytest.raises(ConfigError, match="scene.tool"):
                load_scene(str(path))


def test_a_ball_session_records_its_radius_and_replays(tmp_path):
    """`make-session --tool-radius`: the script presses the ball's lowest point to its
    depth, the bag records the radius in hapticsub.settings, and `replay --check` rebuilds
    the ball from it (the embedded scene has none)."""
    import json
    from hapticsub_ros.devices.scripted import ScriptedStylus
    from hapticsub_ros.recording.bags import bag_info
    from hapticsub_ros.recording.session import make_session, replay
    from hapticsub_ros.tools.cli import main as cli
    scene = tmp_path / 'coarse_patch.yaml'
    scene.write_text('scene:\n  name: flat_patch\n  geometry: {type: flat_patch, rings: 6, '
                     'element_size: 0.03}\n  tissue: paper_default\n  rings: 0\n')
    stylus = ScriptedStylus.for_scene(str(scene), depth=0.01, ramp_s=0.3, hold_s=0.2,
                                      tool_radius=0.02)
    assert stylus.position_at(0.3)[2] == pytest.approx(0.02 - 0.01)
    bag = tmp_path / 'ball'
    steps = make_session(str(bag), str(scene), stylus, tool_radius=0.02)
    assert json.loads(bag_info(str(bag))[1]['hapticsub.settings'])['tool_radius'] == 0.02
    result = replay(str(bag))
    assert result['steps'] == steps and result['first_bad'] is None
    assert cli(['replay', str(bag), '--check']) == 0


def test_the_device_model_of_a_ball_renders_the_balls_force_and_its_slope(patch, tmp_path,
                                                                          monkeypatch):
    """The local force model for the device (core/local_model.py) with a ball: its depth is
    the ball's lowest point's, its stiffness the slope of the ball's own static curve
    (ForceCurve.of_ball, here against the independent static solve), and at the answered
    pose it renders the simulator's force."""
    from hapticsub_ros.core.sim.force_curve import ForceCurve, model_of
    monkeypatch.setenv('ROS_HOME', str(tmp_path))     # the curve computed, not read
    scene, tissue, coarse = patch
    radius, depth = 0.03, 0.02
    curve = ForceCurve.of_ball(coarse, scene.contact_node, radius)
    s = coarse.node_rest[scene.contact_node]
    centre = s + np.array([0.0, 0.0, radius - depth])
    _x, expected = static_ball_press(coarse, centre, radius, centre + [0.0, 0.0, 0.002])
    assert curve.force(depth) == pytest.approx(expected[2], rel=5e-3)
    sim = Simulator(scene.build_mesh(tissue), rings=0, method='implicit', tool_radius=radius)
    force = settle(sim, lambda t: centre + np.array([0.0, 0.0, 0.002 * (1 - t)]))
    model = model_of(sim, ForceCurve.of_simulator(sim, sim.contact), centre, force, 0)
    assert np.allclose(model.force_at(*centre), force, rtol=1e-9, atol=1e-12)
    deeper = model.force_at(*(centre - [0.0, 0.0, 1e-4]))
    assert deeper[2] - force[2] == pytest.approx(curve.slope(depth) * 1e-4, rel=1e-6)
