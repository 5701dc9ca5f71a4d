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
import pickle
from dataclasses import dataclass, field

import numpy as np

from hapticsub_ros.core.ball import check_radius, make_holder
from hapticsub_ros.core.configurations import ConfigurationCache, TableScales
from hapticsub_ros.core.guard import DivergenceGuard
from hapticsub_ros.core.contacts import ContactTracker, push_only
from hapticsub_ros.core.input_filter import ACCEPTED, DROPPED, JUMPED, REANCHORED, \
    InputFilter
from hapticsub_ros.core.point_spread import power_spread
from hapticsub_ros.core import ring_choice
from hapticsub_ros.core.springs import state_energy
from hapticsub_ros.core.subdivision import Topology


def unchanged_scales(_rings, _x_over_l, _valence=None, node=None):
    """K'h/Kh and K'm/Km when no calibration is loaded: the constants stay as they are."""
    return 1.0, 1.0


@dataclass
class StepInfo:
    """What one haptic step did (for diagnostics and recording)."""

    contact: int = -1
    depth: float = 0.0
    rings: int = 0
    kh_scale: float = 1.0
    km_scale: float = 1.0
    event: str = ''
    cg_iterations: int = 0


@dataclass
class Counters:
    """Running counts of inputs dropped and events, for diagnostics."""

    steps: int = 0
    dropped_inputs: int = 0
    subdivisions: int = 0
    coarsenings: int = 0
    resets: int = 0
    jumps: int = 0
    reanchors: int = 0
    events: list = field(default_factory=list)


class SimulatorViews:
    """What the rest of the package reads of a `Simulator` (its state lives there)."""

    @property
    def contact(self):
        """The coarse node the contact is at, -1 for none."""
        return self.tracker.node

    @property
    def contact_kind(self):
        """'node' or 'point' (`choices.CONTACTS`); a ball (`tool_radius` > 0) holds instead."""
        return self.contact_choice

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

    @property
    def armed(self):
        """False after a re-anchor (or a reset from outside) until the tip has been outside
        the tissue: no contact can start meanwhile."""
        return self.filter.armed

    @property
    def scales(self):
        """The calibrated table (rings, x / L, valence, node=) -> (K'h / Kh, K'm / Km)."""
        return self.table.scales

    @scales.setter
    def scales(self, table):
        self.table.scales = table

    @property
    def point_spread(self):
        """The point contact's spread s(|w|^2, x / L)."""
        return getattr(self.holder, 'spread', None)

    @point_spread.setter
    def point_spread(self, spread):
        self.holder.spread = spread


class Simulator(SimulatorViews):
    """Owns the coarse mesh, the configurations, the contact and the input filter.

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
    """

    def __init__(self, coarse, *, h=1e-3, rings=2, method='auto', scales=unchanged_scales,
                 scale_bound=(1.0, 1.0), switch_margin=0.1, sleep_tol=1e-7,
                 sleep_min_nodes=1000, max_jump=0.05, max_speed=5.0, reanchor_after=3,
                 energy_limit=None, contact_range=1.0, contact_kind='node',
                 point_spread=0.0, tool_radius=0.0):
        self.coarse = coarse
        self.h = float(h)
        # The setting (ring_choice.AUTO: chosen per step from the contact's reach) and the
        # count in use now; max_rings bounds the configurations built.
        self.rings = ring_choice.AUTO if rings in ('auto', ring_choice.AUTO) else int(rings)
        self.max_rings = ring_choice.MAX_RINGS if self.rings == ring_choice.AUTO else \
            self.rings
        self.ring_count = self.max_rings
        self.method = method
        self.element_size = coarse.element_size()
        self.base_kh = float(coarse.node_kh[0])         # Kh [N/m] the area scales are of
        self.base_km = float(np.mean(coarse.edge_km))   # Km [N/m]
        self.active_tol = None if sleep_tol is None or coarse.n_nodes < sleep_min_nodes \
            else float(sleep_tol) * self.element_size
        # With rings = 0 no subdivision machinery is built at all.
        self.topology = Topology(coarse.node_rest, coarse.tri_nodes) if self.max_rings \
            else None
        self.coarse_normals = coarse.vertex_normals()
        self.valence = np.diff(coarse.neighbours()[0])
        self.guard = DivergenceGuard(coarse, self.element_size, energy_limit)
        self.table = TableScales(scales, self.valence, self.element_size)
        self.filter = InputFilter(max_jump=max_jump, max_speed=max_speed,
                                  reanchor_after=reanchor_after)
        spread = point_spread if callable(point_spread) else power_spread(float(point_spread))
        self.contact_choice, self.tool_radius = contact_kind, check_radius(tool_radius)
        self.tracker = ContactTracker(coarse, self.coarse_normals, self.element_size,
                                      switch_margin=switch_margin,
                                      contact_range=contact_range, subdivides=self.max_rings > 0,
                                      radius=self.tool_radius)
        self.holder = make_holder(contact_kind, coarse, self.tracker, spread,
                                  self.element_size)
        self.chooser = ring_choice.RingChooser(self.tool_radius / self.element_size) \
            if self.rings == ring_choice.AUTO else None
        self.configs = ConfigurationCache(coarse, self.topology, self.max_rings, h=self.h,
                                          method=method, scale_bound=scale_bound,
                                          active_tol=self.active_tol,
                                          footprint_radius=self.tool_radius)
        self.counters = Counters()
        self.info = StepInfo()

    def precompute(self, nodes=None):
        """Build the configurations (and contact surfaces) of `nodes` (default all)."""
        counts = range(1, self.max_rings + 1) if self.chooser else [self.max_rings]
        for node in range(self.coarse.n_nodes) if nodes is None else nodes:
            for rings in counts:
                cfg = self.configs.get(int(node), rings)
                if node >= 0:
                    self.holder.prepare(cfg if self.max_rings else None, self.configs.get(-1),
                                        int(node))

    # -- the step -----------------------------------------------------------------------
    def step(self, tip, t=None, *, reanchor=False):
        """Advance one haptic step for stylus tip position `tip` (3,) [m].

        `t` is the pose's time [s] (its stamp), used to tell a burst of lost poses from a
        jump; None counts one step since the last. `reanchor` re-anchors at `tip` first
        (a replay repeating a recorded re-anchor).

        Returns the reaction force on the stylus (3,) [N], or None when the input was
        dropped (`input_filter`): the state does not move and nothing should be sent, so
        that the device's own stale-input ramp takes the force down if good input does not
        resume. A re-anchor releases the contact (the state kept: it relaxes, no impulse).
        """
        verdict, tip = self.filter.accept(tip, t, reanchor=reanchor)
        if verdict in (DROPPED, JUMPED):
            self.counters.dropped_inputs += 1
            self.counters.jumps += verdict == JUMPED
            return None
        if verdict == REANCHORED:
            self._release()
            self.counters.reanchors += 1
        tracker = self.tracker
        event = self._track(tip)
        contact = tracker.node
        info = StepInfo(contact=contact, event='reanchor' if verdict != ACCEPTED else event,
                        rings=self.ring_count if contact >= 0 and self.max_rings else 0)
        cfg = self.configs.current
        force = self._hold(cfg, info, tip) if contact >= 0 else cfg.stepper.step(-1)
        info.cg_iterations = cfg.stepper.last_cg_iterations
        counters = self.counters
        counters.steps += 1
        if info.event:
            counters.events.append((counters.steps, info.event, contact))
        if self.guard.check(force, counters.steps, cfg):
            self.reset()
            counters.resets += 1
            info.event = 'reset'
            force = np.zeros(3)
        self.info = info
        return force

    def _track(self, tip):
        """Update which node the contact is at; switch configurations; its event."""
        tracker, filt = self.tracker, self.filter
        before, count = tracker.node, self.ring_count
        event, filt.armed = tracker.update(tip, filt.armed)
        if self.chooser is not None:
            self.ring_count = self.chooser.follow(tracker, tip, self.element_size)
        if tracker.node != before or (tracker.node >= 0 and self.ring_count != count):
            self.configs.switch(tracker.node, self.ring_count)
            if tracker.node < 0:    # ended (a move keeps what the contact holds)
                self.holder.release()
            elif tracker.node == before:
                event = event or 'resubdivide'     # another ring count at the same node
        if event:
            self._count(event)
        return event

    def _count(self, event):
        if event in ('subdivide', 'resubdivide'):
            self.counters.subdivisions += 1
        elif event == 'coarsen':
            self.counters.coarsenings += 1

    def _release(self):
        """End the contact where it is, no impulse."""
        event = self.tracker.release()
        if event:
            self.configs.switch(-1)
            self.holder.release()
            self._count(event)
        if self.chooser is not None:     # the next contact's count is its own reach's
            self.chooser.reset()

    def _hold(self, cfg, info, tip):
        """One step holding the contact under `tip`; fills `info`; the force [N]."""
        hold = self.holder.hold(cfg, self.tracker.node, tip)
        info.depth = hold.depth
        if self.max_rings:
            info.kh_scale, info.km_scale = scales = self.table.at(hold, self.ring_count)
            cfg.apply_scales(scales)
        return push_only(cfg.stepper.hold(hold.held), hold.normal)

    def reanchor(self):
        """Take the next tip as where the stylus is: release the contact (state kept, no
        impulse) and start a new one only once the tip has been outside the tissue."""
        self.filter.reset(armed=False)
        self._release()
        self.counters.reanchors += 1

    def diverged(self):
        """True when the state is non-finite or its energy passed the limit."""
        cfg = self.config
        return self.guard.diverged(cfg.model, cfg.state)

    def reset(self, *, from_outside=False):
        """Back to the coarse mesh at rest, no contact. With `from_outside` a new contact
        starts only once the tip has been outside the tissue (a reset asked for while the
        stylus presses must not grab the tissue again at depth)."""
        self.tracker.node = -1
        self.filter.reset(armed=not from_outside)
        self.configs.reset()
        self.holder.release()
        if self.chooser is not None:
            self.chooser.reset()

    def energy(self):
        """(potential, kinetic) energy of the current state [J], at the constants stepped."""
        cfg = self.config
        return state_energy(cfg.model, cfg.state)

    def warm_up(self, *, precompute_up_to=2000):
        """Compile (or load from cache) every kernel a session runs and build the contact
        configurations (all of them up to `precompute_up_to` coarse nodes), so that the
        first contact never stalls the haptic loop; then back to rest with zero counters."""
        _warm_up(self, precompute_up_to)


def missing_node_factors(sim):
    """The ring counts `sim`'s table has node factors for, when it has some but not for its
    rings (away from the calibrated nodes the force may then be off by 1-7%,
    docs/calibration.md); None when nothing is missing."""
    factors = getattr(sim.scales, 'by_node', None)
    counts = range(1, sim.max_rings + 1) if sim.chooser else [sim.rings]
    if sim.max_rings and factors is not None and any(k not in factors for k in counts):
        return sorted(factors)
    return None


def _warm_up(sim, precompute_up_to):
    """`Simulator.warm_up`: a touch 0.1 mm deep at the highest node, and back."""
    if sim.coarse.n_nodes <= precompute_up_to:
        sim.precompute()
    node = int(np.argmax(sim.coarse.node_rest[:, 2]))
    normal = sim.coarse_normals[node]
    tip = sim.coarse.node_rest[node] + (sim.tool_radius - 1e-4) * normal   # a ball's centre
    for target in (tip, tip + 1e-3 * normal):
        for _ in range(3):
            sim.step(target)
            sim.energy()  # recorded with every step when recording
    sim.reset()
    sim.counters = Counters()


class StaleTableWarning(UserWarning):
    """A table that cannot be checked against the inputs it was calibrated for."""


def build_simulator(scene, tissue, *, rings=None, method=None, tool_radius=None, **kwargs):
    """A Simulator for a loaded Scene and Tissue, with the tissue's table for the scene.

    `contact_kind` ('node' or 'point', default the scene's `contact`) says what the tip
    holds; the point contact's spread is calibrated against the nodal press once a process,
    unless `point_spread` is given. `contact_model` is its old name (deprecated).
    `tool_radius` [m] (default the scene's `tool.radius`, else 0) makes the tip a ball
    (`ball.py`). Other keywords go to `Simulator`. Raises config.ConfigError (naming the
    tissue file and key) when subdivision is on and the tissue has no table for this scene
    or ring count, or for this tool.
    """
    from hapticsub_ros.core.config import ConfigError
    from hapticsub_ros.core.lut import LookupTable, ball_table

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
    if 'contact_model' in options:
        import warnings
        warnings.warn('build_simulator(contact_model=...) is deprecated: use contact_kind=...',
                      DeprecationWarning, stacklevel=2)
        options.setdefault('contact_kind', options.pop('contact_model'))
    contact = options.pop('contact_kind', None) or scene.contact
    spread = options.pop('point_spread', None)
    method = scene.integrator if method is None else method

    def make(kind, point_spread):
        return Simulator(coarse, h=scene.time_step, rings=rings, method=method, scales=scales,
                         scale_bound=bound, contact_kind=kind, point_spread=point_spread,
                         **options)
    if contact == 'point' and spread is None and not radius:   # a ball holds no point
        from hapticsub_ros.core.point_spread import cache_path, load_spread, point_spreads, \
            store_spread
        # Everything the calibrated press depends on, the whole table included.
        key = (coarse.fingerprint(), tissue.home_stiffness, tissue.mesh_stiffness,
               tissue.node_mass, tissue.damping, rings, method, scene.time_step,
               scene.contact_node, bound, repr(sorted(options.items())),
               hashlib.sha256(pickle.dumps(getattr(scales, 'table', None))).hexdigest())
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
