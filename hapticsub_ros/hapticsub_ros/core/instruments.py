"""The instruments on one tissue: each stylus's own input filter, contact, grasp and counts.

A `Simulator` steps one tissue under every instrument (`instruments`, default one unnamed
stylus): each has its own `input_filter.InputFilter`, `contacts.ContactTracker`, holder
(node, point or ball contact), ring chooser and counts, and its last tip. One haptic step
holds every instrument that touches the tissue (`merged.py` puts their held sets into one
`model.Held`); each instrument's force is its own held set's reaction.

A grasp (`Grasp`) holds what the instrument touched to the instrument, in all three
directions: the held points (a node, a point between nodes, or each node a ball held) keep
the offset from the tip they had when the grasp closed, so the tissue follows the tip above
its rest surface or sideways and the reaction pulls the hand back (bilateral, no
`contacts.push_only`). Its nodes are kept by their refinement keys (`subdivision.py`), so
that a grasp survives configuration switches made by the other instruments. It slips when
its force exceeds `max_force` [N].
"""
import math
import re
from dataclasses import dataclass

import numpy as np

from hapticsub_ros.core import ring_choice
from hapticsub_ros.core.ball import make_holder
from hapticsub_ros.core.contacts import ContactTracker, Hold, push_only
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.input_filter import InputFilter
from hapticsub_ros.core.merged import GroupedHolds

#: A ROS namespace's name, as rcl validates one (one or more tokens of letters, digits and
#: underscores, not starting with a digit, separated by '/'); '' is the node's own.
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')


def check_instruments(names):
    """The instrument names as a tuple; InputError naming the instrument and the reason for
    a name that is not a valid ROS namespace (relative, no '//', no trailing '/') or that
    repeats. '' (the default single stylus) is allowed only alone."""
    names = tuple(str(n) for n in names)
    if not names:
        raise InputError("instruments: at least one instrument is needed (default [''])")
    seen = set()
    for name in names:
        if name in seen:
            raise InputError(f"instrument '{name}': named twice in instruments")
        seen.add(name)
        if name == '':
            if len(names) > 1:
                raise InputError("instrument '': the unnamed stylus cannot share the tissue "
                                 'with named instruments (name every instrument)')
            continue
        if not all(_TOKEN.match(t) for t in name.split('/')):
            raise InputError(f"instrument '{name}': not a valid ROS namespace (tokens of "
                             "letters, digits and '_' separated by '/', none starting with "
                             'a digit, no leading or trailing /)')
    return names


@dataclass
class InstrumentCounts:
    """One instrument's counts, for its diagnostics."""

    steps: int = 0
    dropped_inputs: int = 0
    jumps: int = 0
    reanchors: int = 0
    grasps: int = 0
    slips: int = 0
    releases: int = 0


class Grasp:
    """What a closed grasper holds: groups of nodes (by refinement key) with weights, each
    group's point kept at the tip plus its offset [m]."""

    def __init__(self, keys, weights, offsets):
        self.keys = [np.asarray(k, dtype=np.int64) for k in keys]
        self.weights = [np.asarray(w, dtype=np.float64) for w in weights]
        self.offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
        self._cfg = None
        self._nodes = None

    @classmethod
    def of(cls, cfg, held, tip):
        """The grasp of what `held` (a `model.Held`, not grouped) holds in `cfg` now: a
        point's nodes as one group, each node a ball holds as its own."""
        nodes = held.nodes.copy()
        pos = cfg.state.node_pos
        keys = cfg.refinement.keys
        if held.planes.shape[0]:
            groups = [(nodes[k:k + 1], np.ones(1)) for k in range(len(nodes))]
        else:
            groups = [(nodes, held.weights.copy())]
        offsets = [w @ pos[n] - np.asarray(tip) for n, w in groups]
        return cls([keys[n] for n, _ in groups], [w for _, w in groups], offsets)

    def nodes(self, cfg):
        """The groups' node ids in `cfg` (carried by key; a node `cfg` lacks is dropped)."""
        if self._cfg is not cfg:
            keys = cfg.refinement.keys
            out = []
            for k in self.keys:
                at = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
                out.append(at[keys[at] == k].astype(np.int64))
            self._cfg, self._nodes = cfg, out
        return self._nodes

    def n_nodes(self, cfg):
        """How many nodes the grasp holds in `cfg`."""
        return sum(len(n) for n in self.nodes(cfg))


class Instrument:
    """One stylus on the tissue (see the module docstring)."""

    def __init__(self, name, filt, tracker, holder, chooser, ring_count):
        self.name = name
        self.filter, self.tracker, self.holder, self.chooser = filt, tracker, holder, chooser
        self.ring_count = ring_count
        self.tip = np.zeros(3)
        self.force = np.zeros(3)        # the reaction on this stylus at the last step [N]
        self.grasp = None               # a Grasp while the grasper holds
        self.counts = InstrumentCounts()
        # (configuration, groups, Hold, scales) of its last step: what it holds while its
        # tip stays (another instrument's step); None once the tip moves or a grasp
        # changes. A ball's is never kept (what it holds depends on where the nodes are).
        self.held_cache = None

    def reset(self, armed=None):
        """Nothing held nor grasped, no force, the ring chooser at its start; the contact
        ended (its tracker at -1) and, with `armed` given, the filter reset to it."""
        self.tracker.node = -1
        if armed is not None:
            self.filter.reset(armed=armed)
        self.holder.release()
        self.grasp = None
        self.held_cache = None
        self.force = np.zeros(3)
        if self.chooser is not None:
            self.chooser.reset()

    @property
    def touching(self):
        """True while the instrument holds a contact (or a grasp)."""
        return self.tracker.node >= 0

    def contact_key(self):
        """(coarse node, rings) of its contact's subdivided area."""
        return self.tracker.node, self.ring_count


def make_instrument(sim, name, parts):
    """A new instrument: its own filter, tracker, ring chooser and holder (its compiled
    calls then see the same arguments step after step); a point contact shares the first
    one's contact surfaces (built once, ahead of contact)."""
    tracker = ContactTracker(sim.coarse, sim.coarse_normals, sim.element_size,
                             **parts['tracker'])
    holder = make_holder(sim.contact_choice, sim.coarse, tracker, parts['spread'],
                         sim.element_size)
    if sim.instruments and hasattr(holder, '_surfaces'):
        holder._surfaces = sim.instruments[0].holder._surfaces
    chooser = ring_choice.RingChooser(sim.tool_radius / sim.element_size) \
        if sim.rings == ring_choice.AUTO else None
    return Instrument(name, InputFilter(**parts['filter']), tracker, holder, chooser,
                      sim.max_rings)


def check_force(value, key):
    """A force limit [N] > 0 (inf: none); InputError naming `key` otherwise."""
    try:
        force = float(value)
    except (TypeError, ValueError):
        raise InputError(f'{key} must be a force [N], got {value!r}') from None
    if math.isnan(force) or force <= 0.0:
        raise InputError(f'{key} must be a force > 0 [N] (inf: never slips), got {value!r}')
    return force


def set_grasp(sim, inst, closed):
    """`Simulator.set_grasp`: the event ('grasp', 'ungrasp' or '')."""
    if closed and inst.grasp is None and inst.touching:
        cfg = sim.configs.current
        hold = inst.holder.hold(cfg, inst.tracker.node, inst.tip)
        inst.grasp = Grasp.of(cfg, hold.held, inst.tip)
        inst.counts.grasps += 1
        event = 'grasp'
    elif not closed and inst.grasp is not None:
        inst.grasp = None
        event = 'ungrasp'
    else:
        return ''
    inst.held_cache = None
    sim.counters.events.append((sim.counters.steps, event, inst.tracker.node))
    return event


def _groups_of(sim, cfg, inst):
    """(groups for `GroupedHolds.fill`, the `contacts.Hold` its scales are taken at) of
    one instrument this step."""
    node = inst.tracker.node
    grasp = inst.grasp
    if grasp is None:
        hold = inst.holder.hold(cfg, node, inst.tip)
        held = hold.held
        if held.planes.shape[0]:    # a ball's own buffers: its planes get their pushes back
            return [(held.nodes, held.weights, None, held.planes)], hold
        return [(held.nodes.copy(), held.weights.copy(), held.target.copy(), None)], hold
    depth = abs(inst.tracker.depth(node, inst.tip))     # lifted: the press's mirror
    hold = Hold(None, depth, inst.tracker.normals[node], [(1.0, node)])
    groups = [(nodes, w, inst.tip + offset, None) for nodes, w, offset in
              zip(grasp.nodes(cfg), grasp.weights, grasp.offsets) if len(nodes) == len(w)]
    return groups, hold


def hold_all(sim, cfg, info, inst, touching):
    """One step holding every instrument in `touching` (several, or a grasp): each one's
    groups in one grouped held set, each contact's scales on its share of the area; each
    instrument's force its groups' reaction (pushing only, unless grasped). Fills `info`
    for `inst`, the one stepping; a grasp of it that pulls harder than
    `sim.grasp_max_force` slips (event 'slip'). Returns `inst`'s force [N]."""
    groups, owner, holds = [], [], []
    for j in touching:
        cached = j.held_cache
        if j is inst or cached is None or cached[0] is not cfg:
            mine, hold = _groups_of(sim, cfg, j)
            scales = sim.table.at(hold, j.ring_count) if sim.max_rings else None
            cached = (cfg, mine, hold, scales)
            if not sim.tool_radius:
                j.held_cache = cached
        _cfg, mine, hold, scales = cached
        owner.extend([len(holds)] * len(mine))
        groups.extend(mine)
        holds.append((hold, scales))
        if j is inst:
            info.depth = hold.depth
            if scales is not None:
                info.kh_scale, info.km_scale = scales
    if sim.max_rings:
        _apply(cfg, sim._key, touching, [s for _h, s in holds])
    merger = getattr(sim, '_merger', None)
    if merger is None:
        merger = sim._merger = GroupedHolds()
    held, kept, ranges = merger.fill(groups)
    cfg.stepper.hold(held)
    forces = [None] * len(touching)
    for i, f in zip(kept, GroupedHolds.results(held, groups, kept, ranges)):
        k = owner[i]
        forces[k] = f if forces[k] is None else forces[k] + f
    for j, f, (hold, _s) in zip(touching, forces, holds):
        if f is None:              # all it holds another instrument holds: nothing here
            f = np.zeros(3)
        j.force = f if j.grasp is not None else push_only(f, hold.normal)
    if inst.grasp is not None and float(np.linalg.norm(inst.force)) > sim.grasp_max_force:
        inst.grasp = None
        inst.counts.slips += 1
        info.event = 'slip'
    return inst.force if inst.touching else np.zeros(3)


def _apply(cfg, key, touching, scales):
    """Each contact's scales on its share of the area: one area (`key` of one contact)
    takes the first instrument's there; a merged one each contact's."""
    if cfg.owners is None:
        cfg.apply_scales(scales[0])
        return
    by_contact = {}
    for j, pair in zip(touching, scales):
        by_contact.setdefault(j.contact_key(), pair)
    cfg.apply_owner_scales([by_contact[c] for c in key])
