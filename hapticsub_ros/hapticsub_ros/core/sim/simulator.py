"""The haptic simulator: one step for one stylus tip, over cached mesh configurations.

`Simulator.step(tip)` reads as its parts do: the input filter accepts the pose
(`input_filter.py`), the contact tracker says which coarse node the contact is at
(`contacts.ContactTracker`: the k-ring of that node is subdivided on contact, re-subdivided
when it changes, coarsened on release; `configurations.py` builds each configuration once),
the contact says what is held (`contacts.NodeContact` or `PointContact`), the area takes the
calibrated scales for the contact's depth, the stepper steps the held set
(`integrators.Stepper`), and the divergence guard resets a state gone bad. The contact lasts
while the tip is below the rest surface.
"""
import hashlib
import math
import pickle
import numpy as np

from hapticsub_ros.core.contact.ball import check_radius
from hapticsub_ros.core.sim.configurations import ConfigurationCache, TableScales
from hapticsub_ros.core.step.guard import DivergenceGuard
from hapticsub_ros.core.contact.contacts import push_only
from hapticsub_ros.core.contact.input_filter import ACCEPTED, DROPPED, JUMPED, REANCHORED
from hapticsub_ros.core.sim import instruments as tools
from hapticsub_ros.core.sim.instruments import StepInfo
from hapticsub_ros.core.sim.point_spread import power_spread
from hapticsub_ros.core.sim import ring_choice
from hapticsub_ros.core.springs import state_energy
from hapticsub_ros.core.surface.subdivision import Topology


def unchanged_scales(_rings, _x_over_l, _valence=None, node=None):
    """K'h/Kh and K'm/Km when no calibration is loaded: the constants stay as they are."""
    return 1.0, 1.0


class Simulator:
    """Owns the coarse mesh, the configurations, the instruments and how they are held.

    Parameters
    ----------
    coarse : Mesh
        The coarse tissue mesh at rest (constants included).
    h : float
        Haptic step [s].
    rings : int or 'auto'
        Rings subdivided around the contact node; 0 switches subdivision off; 'auto'
        (ring_choice.AUTO) chooses 1-3 per step from the contact's reach (ring_choice.py).
    method : str
        Integrator (`choices.INTEGRATORS`).
    scales : callable
        (rings, x / L, valence, node=coarse node) -> (K'h / Kh, K'm / Km): the calibrated
        look-up table at run time.
    scale_bound : (float, float)
        Largest scales the table returns (the integrator is chosen stable for them).
    switch_margin, contact_range : float
        In element sizes L: the contact moves to another node once the tip is this much
        closer to it; a contact starts only within `contact_range` L of a rest node.
    sleep_tol : float or None
        Sleeping threshold in L (`active.py`), used from `sleep_min_nodes` coarse nodes up
        (below, its bookkeeping costs more than it saves). None steps every node.
    max_jump, max_speed, reanchor_after
        The input filter's (`input_filter.InputFilter`): [m], [m/s], poses.
    contact_kind : str
        What the tip holds (`choices.CONTACTS`): 'node' (the paper's) or 'point'.
    point_spread : float or callable
        The point contact's spread s(|w|^2, x / L) (`point_spread.point_spreads`), or a
        fixed exponent gamma: s = (|w|^2)^(-gamma / 2).
    energy_limit : float or None
        Divergence guard [J]: above it the simulator resets to rest. Default: the energy
        of every node displaced by 10 element sizes, sum(Kh) (10 L)^2 / 2.
    tool_radius : float
        A ball-tipped tool of this radius [m] (`ball.py`): the tip is its centre, and every
        node it would enter is held on its surface. 0: the point (`contact_kind`).
    instruments : sequence of str
        The instruments on the tissue, by name (a ROS namespace each,
        `instruments.check_instruments`); default one unnamed stylus. `step(...,
        instrument=i)` moves instrument i; every step holds all that touch.
    grasp_max_force : float
        A grasp slips once its force exceeds this [N] (`set_grasp`).
    """

    def __init__(self, coarse, *, h=1e-3, rings=2, method='auto', scales=unchanged_scales,
                 scale_bound=(1.0, 1.0), switch_margin=0.1, sleep_tol=1e-7,
                 sleep_min_nodes=1000, max_jump=0.05, max_speed=5.0, reanchor_after=3,
                 energy_limit=None, contact_range=1.0, contact_kind='node',
                 point_spread=0.0, tool_radius=0.0, instruments=('',),
                 grasp_max_force=math.inf):
        self.coarse = coarse
        self.h = float(h)
        # The setting (ring_choice.AUTO: chosen per step from the contact's reach) and the
        # count in use now; max_rings bounds the configurations built.
        self.rings = ring_choice.AUTO if rings in ('auto', ring_choice.AUTO) else int(rings)
        self.max_rings = ring_choice.MAX_RINGS if self.rings == ring_choice.AUTO else \
            self.rings
        self.method = method
        self.element_size = coarse.element_size()
        self.base_kh = float(coarse.node_kh[0])         # Kh [N/m] the area scales are of
        self.base_km = float(np.mean(coarse.edge_km))   # Km [N/m]
        active_tol = None if sleep_tol is None or coarse.n_nodes < sleep_min_nodes \
            else float(sleep_tol) * self.element_size
        # With rings = 0 no subdivision machinery is built at all.
        self.topology = Topology(coarse.node_rest, coarse.tri_nodes) if self.max_rings \
            else None
        self.coarse_normals = coarse.vertex_normals()
        self.guard = DivergenceGuard(coarse, self.element_size, energy_limit)
        self.table = TableScales(scales, np.diff(coarse.neighbours()[0]), self.element_size)
        spread = point_spread if callable(point_spread) else power_spread(float(point_spread))
        self.contact_kind, self.tool_radius = contact_kind, check_radius(tool_radius)
        self.grasp_max_force = tools.check_force(grasp_max_force, 'grasp_max_force')
        parts = dict(filter=dict(max_jump=max_jump, max_speed=max_speed,
                                 reanchor_after=reanchor_after),
                     tracker=dict(switch_margin=switch_margin, contact_range=contact_range,
                                  subdivides=self.max_rings > 0, radius=self.tool_radius),
                     contact=contact_kind, spread=spread, surfaces={},
                     auto=self.rings == ring_choice.AUTO, max_rings=self.max_rings)
        self.instruments = [tools.make_instrument(name, coarse, self.coarse_normals,
                                                  self.element_size, parts)
                            for name in tools.check_instruments(instruments)]
        self.configs = ConfigurationCache(coarse, self.topology, self.max_rings, h=self.h,
                                          method=method, scale_bound=scale_bound,
                                          active_tol=active_tol,
                                          footprint_radius=self.tool_radius)
        self.hands = tools.Hands(self.instruments, self.configs, self.table,
                                 subdivides=self.max_rings > 0, tool_radius=self.tool_radius,
                                 grasp_max_force=self.grasp_max_force)
        self.events = []     # (total step count, event, coarse node) of each event
        self.info = StepInfo()

    @property
    def counters(self):
        """The totals over the instruments' counts (`instruments.Counts`), a new object."""
        return tools.Counts.total(inst.counts for inst in self.instruments)

    def precompute(self, nodes=None):
        """Build the configurations (and contact surfaces) of `nodes` (default all)."""
        counts = range(1, self.max_rings + 1) if self.rings == ring_choice.AUTO else \
            [self.max_rings]
        holders = {id(i.holder): i.holder for i in self.instruments}.values()
        self.configs.precompute(range(self.coarse.n_nodes) if nodes is None else nodes,
                                counts, holders)

    # -- the step -----------------------------------------------------------------------
    def step(self, tip, t=None, *, reanchor=False, instrument=0, h=None):
        """Advance one haptic step for stylus tip position `tip` (3,) [m] of `instrument`
        (an index of `instruments`; the others are held where their last tips were), by
        `h` [s] (default the simulator's; at most that: several instruments' poses share
        the haptic period, so that each pose steps h / their number).

        `t` is the pose's time [s] (its stamp), used to tell a burst of lost poses from a
        jump; None counts one step since the last. `reanchor` re-anchors at `tip` first
        (a replay repeating a recorded re-anchor).

        Returns the reaction force on the stylus (3,) [N], or None when the input was
        dropped (`input_filter`): the state does not move and nothing should be sent, so
        that the device's own stale-input ramp takes the force down if good input does not
        resume. A re-anchor releases the contact (the state kept: it relaxes, no impulse).
        The instrument's force is its own reaction (`Instrument.force`); a grasp that
        slips ends with the event 'slip'. What the step did is `info` (and the
        instrument's `info`).
        """
        inst, hands = self.instruments[instrument], self.hands
        verdict, tip = inst.filter.accept(tip, t, reanchor=reanchor)
        counts = inst.counts
        if verdict in (DROPPED, JUMPED):
            counts.dropped_inputs += 1
            counts.jumps += verdict == JUMPED
            return None
        if verdict == REANCHORED:
            hands.release(inst)
            counts.reanchors += 1
        inst.tip[:] = tip
        inst.held_cache = None
        event = hands.track(inst, tip, self.element_size)
        contact = inst.tracker.node
        info = StepInfo(contact=contact, event='reanchor' if verdict != ACCEPTED else event,
                        rings=inst.ring_count if contact >= 0 and self.max_rings else 0)
        cfg = self.configs.current
        if h is not None:
            cfg.stepper.use_step(h)
        touching = hands.touching
        if not touching:
            force = cfg.stepper.step(-1)
        elif len(touching) == 1 and touching[0].grasp is None:
            held = touching[0]
            force = hands.one(cfg, info if held is inst else StepInfo(), held)
            if held is not inst:
                force = np.zeros(3)
        else:
            force = hands.all(cfg, info, inst)
        counts.steps += 1
        inst.info = info
        info.cg_iterations = cfg.stepper.last_cg_iterations
        if info.event:
            self.events.append((self.counters.steps, info.event, contact))
        if self.guard.check(force, cfg):
            self.reset()
            counts.resets += 1
            info.event = 'reset'
            force = np.zeros(3)
        info.node, info.grasped = inst.tracker.node, inst.grasp is not None
        info.armed = inst.filter.armed
        self.info = info
        return force

    def release(self, instrument):
        """End `instrument`'s contact and grasp (its device went quiet), no impulse."""
        self.hands.release(self.instruments[instrument])
        self.instruments[instrument].counts.releases += 1

    def set_grasp(self, instrument, closed):
        """Instrument i's grasper closed or opened (`instruments.Hands.grasp`): its event
        ('grasp', 'ungrasp' or ''), logged in `events`."""
        inst = self.instruments[instrument]
        event = self.hands.grasp(self.configs.current, inst, closed)
        if event:
            self.events.append((self.counters.steps, event, inst.tracker.node))
        return event

    def reset(self, *, from_outside=False):
        """Back to the coarse mesh at rest, no contact. With `from_outside` a new contact
        starts only once the tip has been outside the tissue (a reset asked for while the
        stylus presses must not grab the tissue again at depth)."""
        self.hands.reset(armed=not from_outside)
        self.configs.reset()

    def warm_up(self, *, precompute_up_to=2000):
        """Compile (or load from cache) every kernel a session runs and build the contact
        configurations (all of them up to `precompute_up_to` coarse nodes), so that the
        first contact never stalls the haptic loop: a touch 0.1 mm deep at the highest
        node, and back; then back to rest with zero counts and no events."""
        if self.coarse.n_nodes <= precompute_up_to:
            self.precompute()
        node = int(np.argmax(self.coarse.node_rest[:, 2]))
        normal = self.coarse_normals[node]
        tip = self.coarse.node_rest[node] + (self.tool_radius - 1e-4) * normal  # its centre
        for target in (tip, tip + 1e-3 * normal):
            for _ in range(3):
                self.step(target)
                self.energy()  # recorded with every step when recording
        self.reset()
        for inst in self.instruments:
            inst.counts = tools.Counts()
        self.events = []
        self.guard.restart()

    # -- what the rest of the package reads ---------------------------------------------
    @property
    def contact(self):
        """The coarse node the (first) instrument's contact is at, -1 for none."""
        return self.instruments[0].tracker.node

    @property
    def config(self):
        """The current configuration (`configurations.Configuration`)."""
        return self.configs.current

    @property
    def mesh(self):
        """The current configuration's mesh: rest geometry, its built constants, and its
        state's positions and velocities (the same arrays)."""
        return self.configs.current.mesh

    def positions(self):
        """(N, 3) node positions of the current configuration [m] (a copy)."""
        return self.configs.current.state.node_pos.copy()

    def energy(self):
        """(potential, kinetic) energy of the current state [J], at the constants stepped."""
        cfg = self.configs.current
        return state_energy(cfg.model, cfg.state)

    @property
    def point_spread(self):
        """The point contact's spread s(|w|^2, x / L) (None for a node or ball contact)."""
        return getattr(self.instruments[0].holder, 'spread', None)

    @point_spread.setter
    def point_spread(self, spread):
        for inst in self.instruments:
            inst.holder.spread = spread


def missing_node_factors(sim):
    """The ring counts `sim`'s table has node factors for, when it has some but not for its
    rings (away from the calibrated nodes the force may then be off by 1-7%,
    docs/calibration.md); None when nothing is missing."""
    factors = getattr(sim.table.scales, 'by_node', None)
    counts = range(1, sim.max_rings + 1) if sim.rings == ring_choice.AUTO else \
        [sim.rings]
    if sim.max_rings and factors is not None and any(k not in factors for k in counts):
        return sorted(factors)
    return None


class StaleTableWarning(UserWarning):
    """A table that cannot be checked against the inputs it was calibrated for."""


def build_simulator(scene, tissue, *, rings=None, method=None, tool_radius=None, **kwargs):
    """A Simulator for a loaded Scene and Tissue, with the tissue's table for the scene.

    `contact_kind` ('node' or 'point', default the scene's `contact`) says what the tip
    holds; the point contact's spread is calibrated against the nodal press once a process,
    unless `point_spread` is given.
    `tool_radius` [m] (default the scene's `tool.radius`, else 0) makes the tip a ball
    (`ball.py`). Other keywords go to `Simulator`. Raises config.ConfigError (naming the
    tissue file and key) when subdivision is on and the tissue has no table for this scene
    or ring count, or for this tool.
    """
    from hapticsub_ros.core.files.config import ConfigError
    from hapticsub_ros.core.files.lut import LookupTable, ball_table

    coarse = scene.build_mesh(tissue)
    rings = scene.rings if rings is None else rings
    rings = ring_choice.AUTO if rings in ('auto', ring_choice.AUTO) else int(rings)
    radius = check_radius(scene.tool_radius if tool_radius is None else tool_radius)
    extent = float(np.ptp(coarse.node_rest, axis=0).max())
    if radius > 0.5 * extent:
        raise ConfigError(f"{scene.path or scene.name}: key 'scene.tool.radius' ({radius:g} m) "
                          f'is larger than half the scene\'s mesh ({extent:g} m across)')
    if radius:
        kwargs['tool_radius'] = radius
    scales, bound = unchanged_scales, (1.0, 1.0)
    if rings:
        lut = LookupTable.for_scene(tissue, scene.name)
        counts = range(1, ring_choice.MAX_RINGS + 1) if rings == ring_choice.AUTO else [rings]
        for k in counts:
            if k not in lut.rings:
                raise ConfigError(f"{tissue.path}: key 'lut.{scene.name}.ring{k}_kh_scale' is "
                                  f'missing (the scene asks for {k} rings)')
        lut.check_mesh(coarse)
        if not lut.check_inputs(coarse, tissue, scene):
            import warnings
            warnings.warn(f'{lut.source}: the table records no inputs (written before they '
                          'were), so whether it is stale cannot be checked; recalibrate to '
                          'record them', StaleTableWarning, stacklevel=2)
        if radius:   # never a ball run uncalibrated: its table, or the command making it
            lut = ball_table(lut, coarse, tissue, scene, radius, counts)
        bounds = [lut.bound(k) for k in counts]
        scales, bound = lut, (max(b[0] for b in bounds), max(b[1] for b in bounds))
    options = dict(kwargs)
    options.setdefault('grasp_max_force', tissue.grasp_max_force_n)
    contact = options.pop('contact_kind', None) or scene.contact
    spread = options.pop('point_spread', None)
    method = scene.integrator if method is None else method

    def make(kind, point_spread):
        return Simulator(coarse, h=scene.time_step, rings=rings, method=method, scales=scales,
                         scale_bound=bound, contact_kind=kind, point_spread=point_spread,
                         **options)
    if contact == 'point' and spread is None and not radius:   # a ball holds no point
        from hapticsub_ros.core.sim.point_spread import cache_path, load_spread, point_spreads, \
            store_spread
        # Everything the calibrated press depends on, the whole table included.
        key = (coarse.fingerprint(), tissue.home_stiffness, tissue.mesh_stiffness,
               tissue.node_mass, tissue.damping, rings, method, scene.time_step,
               scene.contact_node, bound, repr(sorted(
                   (k, v) for k, v in options.items() if k not in PER_INSTRUMENT)),
               hashlib.sha256(pickle.dumps(getattr(scales, 'table', None))).hexdigest())
        if not tissue.law.linear or tissue.law.relaxes:   # a linear tissue's key as it was
            key += (tissue.law.digest().hex(),)
        spread = _SPREADS.get(key)
        if spread is None:   # calibrated once a machine (seconds), kept in a file
            path = cache_path(key)
            spread = load_spread(path)
            if spread is None:
                spread = point_spreads(make, scene.contact_node)
                store_spread(path, spread)
            _SPREADS[key] = spread
    return make(contact, 0.0 if spread is None else spread)


_SPREADS = {}   # build_simulator's calibrated point-contact spreads, by what sets them
# Options that do not change the single press the spread is calibrated on.
PER_INSTRUMENT = ('instruments', 'grasp_max_force')
