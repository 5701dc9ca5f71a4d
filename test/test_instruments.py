"""Several instruments on one tissue, and the grasp: against an independent static solve
(written here: dense Newton on the coarse mesh's spring energy), the single press, and the
press's mirror."""
import numpy as np
import pytest

from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.sim.instruments import check_instruments
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh
from hapticsub_ros.core.model import BALL_GROUP, POINT_GROUP, END, TARGET, REACTION, \
    grouped_held, node_held
from hapticsub_ros.core.sim.simulator import build_simulator

DEPTH = 0.010   # [m]


@pytest.fixture(scope='module')
def flat():
    scene = load_scene('flat_patch')
    return scene, load_tissue(scene.tissue)


def static_two_node_solve(mesh, held, targets):
    """The coarse mesh's equilibrium with nodes `held` at `targets` (k, 3) [m]: Newton's
    method on U = sum Kh/2 |x - x0|^2 + sum Km/2 (|xj - xi| - r)^2 with its exact Hessian
    (dense); returns each held node's reaction, the sum of the spring forces on it [N]."""
    n = mesh.n_nodes
    x = mesh.node_rest.copy()
    x[held] = targets
    free = np.setdiff1d(np.arange(n), held)
    dof = (3 * free[:, None] + np.arange(3)).ravel()
    edges, km, r = mesh.edge_nodes, mesh.edge_km, mesh.edge_rest_length

    def forces_and_hessian(x):
        f = -mesh.node_kh[:, None] * (x - mesh.node_rest)
        hess = np.diag(np.repeat(mesh.node_kh, 3))
        d = x[edges[:, 1]] - x[edges[:, 0]]
        length = np.linalg.norm(d, axis=1)
        pull = (km * (length - r) / length)[:, None] * d     # on node i, towards j
        np.add.at(f, edges[:, 0], pull)
        np.add.at(f, edges[:, 1], -pull)
        for e, (i, j) in enumerate(edges):
            u = d[e] / length[e]
            block = km[e] * ((1 - r[e] / length[e]) * np.eye(3) +
                             r[e] / length[e] * np.outer(u, u))
            for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                hess[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sign * block
        return f, hess

    for _ in range(30):
        f, hess = forces_and_hessian(x)
        step = np.linalg.solve(hess[np.ix_(dof, dof)], f.ravel()[dof])
        x.ravel()[dof] += step
        if np.abs(step).max() < 1e-13:
            break
    f, _ = forces_and_hessian(x)
    return f[held]


def press(scene, tissue, nodes, depth=DEPTH, steps=1500, off=(0.0, 0.0, 0.0), **options):
    """Each instrument presses its node (`off` [m] beside it) to `depth`, ramped over 500
    steps, held; the instruments take turns at h / their number. Returns (forces,
    simulator)."""
    sim = build_simulator(scene, tissue, instruments=[f'hand{k}' for k in range(len(nodes))],
                          **options)
    rest = sim.coarse.node_rest + off
    for k in range(steps):
        x = depth * min(1.0, k / 500)
        for i, n in enumerate(nodes):
            sim.step(rest[n] - [0.0, 0.0, x], instrument=i, h=sim.h / len(nodes))
    return [inst.force.copy() for inst in sim.instruments], sim


def neighbours(sim, node, distance):
    """The coarse node nearest to `distance` [m] from `node`."""
    dist = np.linalg.norm(sim.coarse.node_rest - sim.coarse.node_rest[node], axis=1)
    return int(np.argmin(np.abs(dist - distance)))


def test_two_points_at_neighbouring_nodes_hold_the_statics_of_both_nodes_held(flat):
    """Pressed and held, each wrench is the reaction of the merged configuration's static
    equilibrium with both nodes held (the independent solve on its fine mesh and scaled
    constants): the step holds both at once. Against the coarse mesh with both held the
    magnitude is within 4% (measured 3.3%: the area is calibrated for one contact, and the
    fine mesh couples two neighbouring contacts more weakly than the coarse spring joining
    them; docs/benchmarks/instruments.md)."""
    scene, tissue = flat
    sim = build_simulator(scene, tissue)
    a = scene.contact_node
    b = neighbours(sim, a, sim.element_size)
    forces, sim = press(scene, tissue, [a, b])
    cfg = sim.config
    assert len(cfg.owners) == 2              # one merged area
    fine = cfg.mesh.copy()
    fine.node_kh[:], fine.edge_km[:] = cfg.model.node_kh, cfg.model.edge_km
    expected = static_two_node_solve(fine, [a, b], fine.node_rest[[a, b]] - [0, 0, DEPTH])
    for got, want in zip(forces, expected):
        assert np.linalg.norm(got - want) <= 1e-6 * np.linalg.norm(want)
    coarse = sim.coarse
    on_coarse = static_two_node_solve(coarse, [a, b], coarse.node_rest[[a, b]] - [0, 0, DEPTH])
    for got, want in zip(forces, on_coarse):
        assert abs(np.linalg.norm(got) / np.linalg.norm(want) - 1) <= 0.04
    # The coupling is there: each presses less than alone (the other carries the springs).
    alone, _ = press(scene, tissue, [a])
    assert forces[0][2] < alone[0][2] * (1 - 5e-3)


@pytest.mark.parametrize('off, apart', [((0.0, 0.0, 0.0), 0.060),
                                        ((0.006, 0.004, 0.0), 0.090)])
def test_two_points_far_apart_each_feel_a_single_press(flat, off, apart):
    """On the nodes 60 mm apart, and between nodes (the point held in the merged area's own
    triangles) 90 mm apart, each wrench is the single press's within 0.5% (between nodes
    60 mm apart: 0.63%, the lateral part; docs/benchmarks/instruments.md)."""
    scene, tissue = flat
    sim = build_simulator(scene, tissue)
    a = scene.contact_node
    b = neighbours(sim, a, apart)
    both, sim2 = press(scene, tissue, [a, b], off=off)
    assert sim2.config.owners is not None
    for node, force in zip((a, b), both):
        alone, _ = press(scene, tissue, [node], off=off)
        assert np.linalg.norm(force - alone[0]) <= 5e-3 * np.linalg.norm(alone[0])


def test_a_merged_area_is_subdivided_once_and_conserves_mass(flat):
    scene, tissue = flat
    _, sim = press(scene, tissue, [0, 2], steps=3)
    cfg = sim.config
    one = [sim.configs.get(n, 2).refinement for n in (0, 2)]
    merged = cfg.refinement
    assert np.isclose(cfg.mesh.node_mass.sum(), sim.coarse.node_mass.sum(), rtol=1e-12)
    # Every fine node of each contact's own area is in the merged one, at the same rest
    # position (subdivided once: the same Loop points, no level-2 points).
    for ref in one:
        keys = ref.keys[ref.area_nodes]
        at = np.searchsorted(merged.keys, keys)
        assert np.array_equal(merged.keys[at], keys)
        assert np.allclose(merged.mesh.node_rest[at], ref.mesh.node_rest[ref.area_nodes])
    assert merged.mesh.node_level.max() == 1
    # The shares split the area: disjoint, all of it.
    nodes = np.concatenate([o[0] for o in cfg.owners])
    edges = np.concatenate([o[2] for o in cfg.owners])
    assert np.array_equal(np.sort(nodes), merged.area_nodes)
    assert np.array_equal(np.sort(edges), np.sort(merged.area_edges))


def grasp_and_lift(scene, tissue, height, *, rings, steps=1500, max_force=np.inf):
    """Touch the centre 0.5 mm deep, grasp, lift the tip to `height` above the rest
    surface, hold: (the force, the simulator, the events)."""
    sim = build_simulator(scene, tissue, rings=rings, instruments=['left'],
                          grasp_max_force=max_force)
    top = sim.coarse.node_rest[scene.contact_node]
    for _ in range(50):
        sim.step(top - [0.0, 0.0, 0.0005])
    assert sim.set_grasp(0, True) == 'grasp'
    for k in range(steps):
        sim.step(top + [0.0, 0.0, -0.0005 + (height + 0.0005) * min(1.0, k / 500)])
    return sim.instruments[0].force.copy(), sim


@pytest.mark.parametrize('rings', [1, 2, 3])
def test_lifting_by_x_takes_the_force_of_pressing_by_x(flat, rings):
    """The flat patch's mirror symmetry: a lift of x is a press of x upside down; with
    subdivision, the calibrated table taken at |x| keeps it."""
    scene, tissue = flat
    lifted, sim = grasp_and_lift(scene, tissue, DEPTH, rings=rings)
    pressed, _ = press(scene, tissue, [scene.contact_node], rings=rings)
    assert lifted[2] < 0.0 < pressed[0][2]             # the lift pulls the hand back down
    assert abs(np.linalg.norm(lifted) / np.linalg.norm(pressed[0]) - 1) <= 5e-3
    assert sim.config.mesh.node_pos[:, 2].max() > 0.9 * DEPTH   # the tissue went up


def test_a_grasp_slips_above_its_force_and_the_tissue_relaxes_without_an_impulse(flat):
    scene, tissue = flat
    peak, _ = grasp_and_lift(scene, tissue, DEPTH, rings=2)
    limit = 0.5 * np.linalg.norm(peak)
    force, sim = grasp_and_lift(scene, tissue, DEPTH, rings=2, max_force=limit)
    inst = sim.instruments[0]
    assert inst.grasp is None and inst.counts.slips == 1
    assert [e for _s, e, _n in sim.events if e == 'slip'] == ['slip']
    assert np.allclose(force, 0.0)              # above the surface: nothing holds the hand
    energy = []
    top = sim.coarse.node_rest[scene.contact_node]
    for _ in range(300):
        sim.step(top + [0.0, 0.0, DEPTH])
        energy.append(sum(sim.energy()))
    assert np.all(np.diff(energy) <= 1e-12)      # it relaxes: never energy created


def test_opening_the_grasper_releases_and_a_closed_grasper_in_the_air_holds_nothing(flat):
    scene, tissue = flat
    force, sim = grasp_and_lift(scene, tissue, 0.004, rings=2, steps=600)
    assert force[2] < 0.0
    assert sim.set_grasp(0, False) == 'ungrasp'
    top = sim.coarse.node_rest[scene.contact_node]
    assert np.allclose(sim.step(top + [0.0, 0.0, 0.004]), 0.0)
    assert sim.contact < 0                           # above the surface: the contact ended
    assert sim.set_grasp(0, True) == ''              # nothing touched, nothing grasped


def test_a_grasp_drags_the_tissue_sideways_and_the_reaction_pulls_back(flat):
    scene, tissue = flat
    sim = build_simulator(scene, tissue, instruments=['left'])
    top = sim.coarse.node_rest[scene.contact_node]
    for _ in range(50):
        sim.step(top - [0.0, 0.0, 0.002])
    sim.set_grasp(0, True)
    for k in range(800):
        f = sim.step(top + [0.005 * min(1.0, k / 300), 0.0, -0.002])
    assert f[0] < -0.05 * abs(f[2]) and f[0] < 0.0   # pulled back against the drag


def test_instrument_names_are_checked():
    assert check_instruments(['left', 'right']) == ('left', 'right')
    assert check_instruments(['']) == ('',)
    for bad, words in ((['left', 'left'], 'named twice'), (['1left'], 'not a valid ROS'),
                       (['/left'], 'not a valid ROS'), (['a b'], 'not a valid ROS'),
                       (['left/'], 'not a valid ROS'), (['', 'right'], 'unnamed'),
                       ([], 'at least')):
        with pytest.raises(InputError, match=words):
            check_instruments(bad)


def test_one_group_of_a_grouped_held_set_steps_as_the_plain_held_node():
    """The grouped form with one point group is the plain one (to round-off); two groups
    hold two nodes at once, each at its target."""
    v, f = flat_patch(3, 0.03)
    results = []
    for grouped in (False, True):
        mesh = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2)
        stepper = Stepper(mesh, 1e-3, method='implicit')
        target = mesh.node_rest[0] - [0.0, 0.0, 0.004]
        if grouped:
            held = grouped_held(1, (POINT_GROUP,))
            held.nodes[0] = 0
            held.groups[0, END] = 1
            held.group_out[0, TARGET:TARGET + 3] = target
        else:
            held = node_held(0, target)
        for _ in range(20):
            force = stepper.hold(held)
        results.append((force, mesh.node_pos.copy()))
        if grouped:
            assert np.allclose(held.group_out[0, REACTION:REACTION + 3], force)
    assert np.allclose(results[0][0], results[1][0], rtol=1e-9, atol=1e-12)
    assert np.allclose(results[0][1], results[1][1], rtol=0, atol=1e-12)
    mesh = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2)
    stepper = Stepper(mesh, 1e-3, method='implicit')
    held = grouped_held(2, (POINT_GROUP, POINT_GROUP))
    held.nodes[:] = [0, 5]
    held.groups[:, END] = [1, 2]
    goals = mesh.node_rest[[0, 5]] - [[0.0, 0.0, 0.003], [0.0, 0.0, 0.006]]
    held.group_out[:, TARGET:TARGET + 3] = goals
    stepper.hold(held)
    assert np.allclose(mesh.node_pos[[0, 5]], goals, atol=1e-12)
    assert BALL_GROUP != POINT_GROUP


def test_the_local_model_of_a_grasp_pulls_and_its_end_is_ramped_not_stepped():
    """KIND_GRASP: a spring to the grasped point, pulling as well as pushing, through the
    wire's values; the hand's loop goes from a grasp's pull to the next model's force over
    the ramp time when the grasp ends (never a step), and a stale grasp ramps out."""
    from hapticsub_ros.core.local_model import KIND_GRASP, KIND_PLANE, LocalForceModel
    from hapticsub_ros.devices.base import ForceCommand
    from hapticsub_ros.devices.hand import HandForce
    grasp = LocalForceModel(0, (0.0, 0.0, 0.01), (0.0, 0.0, -0.7), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 1.0), 70.0, kind=KIND_GRASP)
    assert grasp.force_at(0.0, 0.0, 0.02) == pytest.approx((0.0, 0.0, -1.4))
    assert grasp.force_at(0.001, 0.0, 0.01) == pytest.approx((-0.07, 0.0, -0.7))
    again = LocalForceModel.from_list(grasp.to_list())
    assert again.kind == KIND_GRASP and again.force_at(0.0, 0.0, 0.02)[2] == \
        pytest.approx(-1.4)
    hand = HandForce(ForceCommand(max_force=8.0, timeout_s=0.05, ramp_s=0.1),
                     passivity=False)
    tip = (0.0, 0.0, 0.01)
    out = []
    for k in range(300):
        now = k * 1_000_000
        if k < 100:
            hand.set_model(LocalForceModel(now, tip, (0.0, 0.0, -0.7), (0.0, 0.0, 0.0),
                                           (0.0, 0.0, 1.0), 70.0, kind=KIND_GRASP), now)
        else:   # slipped: above the surface, nothing to render
            hand.set_model(LocalForceModel(now, tip, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                           (0.0, 0.0, 1.0), 70.0, kind=KIND_PLANE), now)
        out.append(hand.update(now, tip)[2])
    out = np.array(out)
    assert out[99] == pytest.approx(-0.7, abs=1e-3)
    steps = np.abs(np.diff(out[99:]))
    assert steps.max() <= 0.7 / 100 * 1.01        # a 100 ms ramp: at most 1% a tick
    assert out[205] == pytest.approx(0.0, abs=1e-9) and hand.releases == 1


def test_each_share_of_a_merged_area_takes_its_own_contacts_constants(flat):
    """Pressed 4 and 14 mm deep 60 mm apart (one merged area, two shares at different
    calibrated constants): against the coarse mesh with both nodes held (the solve written
    here), the deep press within 0.5%, the shallow one's normal force too (its lateral
    part is the coarse mesh's stronger coupling, as for neighbours). One set of constants
    for the whole area puts the deep press 30% off."""
    scene, tissue = flat
    sim = build_simulator(scene, tissue, instruments=['left', 'right'])
    rest = sim.coarse.node_rest
    b = neighbours(sim, 0, 0.060)
    depths = (0.004, 0.014)
    for k in range(1500):
        w = min(1.0, k / 500)
        for i, (node, depth) in enumerate(zip((0, b), depths)):
            sim.step(rest[node] - [0.0, 0.0, depth * w], instrument=i, h=sim.h / 2)
    assert sim.config.owners is not None
    goals = np.array([rest[0] - [0, 0, depths[0]], rest[b] - [0, 0, depths[1]]])
    shallow, deep = static_two_node_solve(sim.coarse, [0, b], goals)
    got_shallow, got_deep = (inst.force for inst in sim.instruments)
    assert np.linalg.norm(got_deep - deep) <= 5e-3 * np.linalg.norm(deep)
    assert abs(got_shallow[2] / shallow[2] - 1) <= 5e-3


def test_each_count_is_kept_once_by_its_instrument_and_the_totals_are_their_sum(flat):
    """One count type: each instrument counts its own steps, dropped inputs and the area
    events its contact made; the simulator's totals are their sum, and a warm-up leaves
    every count at zero and no event."""
    from hapticsub_ros.core.sim.instruments import Counts
    scene, tissue = flat
    sim = build_simulator(scene, tissue, instruments=['left', 'right'])
    sim.warm_up()
    assert sim.counters == Counts() and sim.events == []
    assert all(inst.counts == Counts() for inst in sim.instruments)
    a = scene.contact_node
    b = neighbours(sim, a, 0.060)
    rest = sim.coarse.node_rest
    for _ in range(20):
        sim.step(rest[a] - [0.0, 0.0, 0.002], instrument=0)
    for _ in range(5):
        sim.step(rest[b] + [0.0, 0.0, 0.002], instrument=1)     # above: no contact
    assert sim.step(rest[b] + [0.0, 0.0, 0.3], instrument=1) is None    # a jump: dropped
    sim.step(rest[a] + [0.0, 0.0, 0.002], instrument=0)         # left's contact ends
    left, right = (inst.counts for inst in sim.instruments)
    assert (left.steps, left.subdivisions, left.coarsenings) == (21, 1, 1)
    assert (right.steps, right.dropped_inputs, right.subdivisions) == (5, 1, 0)
    total = sim.counters
    assert total == Counts.total([left, right])
    assert (total.steps, total.dropped_inputs, total.subdivisions) == (26, 1, 1)
    assert [(s, e) for s, e, _n in sim.events] == [(1, 'subdivide'), (26, 'coarsen')]


def test_the_device_model_describes_the_step_that_made_its_force(flat):
    """model_of reads what the step did (the instrument's StepInfo), not the simulator as
    it is afterwards: a grasp closed after a press step leaves that step's model a push;
    the next step's, taken in the grasp, pulls (KIND_GRASP)."""
    from hapticsub_ros.core.sim.force_curve import ForceCurve, model_of
    from hapticsub_ros.core.local_model import KIND_GRASP, KIND_PLANE
    scene, tissue = flat
    sim = build_simulator(scene, tissue, instruments=['left'])
    curve = ForceCurve.of_simulator(sim, scene.contact_node)
    tip = sim.coarse.node_rest[scene.contact_node] - [0.0, 0.0, 0.002]
    for _ in range(50):
        force = sim.step(tip)
    assert sim.set_grasp(0, True) == 'grasp'
    pressed = model_of(sim, curve, tip, force, 0)
    assert pressed.kind == KIND_PLANE and pressed.active
    force = sim.step(tip)
    assert model_of(sim, curve, tip, force, 1).kind == KIND_GRASP
