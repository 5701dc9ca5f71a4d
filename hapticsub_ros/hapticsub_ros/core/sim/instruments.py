"""The instruments on one tissue: each stylus's own input filter, contact, grasp and counts.

A `Simulator` steps one tissue under every instrument (`instruments`, default one unnamed
stylus): each has its own `input_filter.InputFilter`, `contacts.ContactTracker`, holder
(node, point or ball contact), ring chooser, counts (`Counts`: the simulator's totals are
their sum) and last step (`StepInfo`), and its last tip. `Hands` tracks their contacts and
holds them: one haptic step holds every instrument that touches the tissue (`merged.py`
puts their held sets into one `model.Held`); each instrument's force is its own held
set's reaction.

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
from dataclasses import dataclass, fields

import numpy as np

from hapticsub_ros.core.sim import ring_choice
from hapticsub_ros.core.contact.ball import make_holder
from hapticsub_ros.core.contact.contacts import ContactTracker, Hold, push_only
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.contact.input_filter import InputFilter
from hapticsub_ros.core.sim.merged import GroupedHolds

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
class Counts:
    """One instrument's running counts, for diagnostics: the inputs it dropped and the
    events its steps made (a subdivision or coarsening of the tissue, a divergence reset).
    A simulator's totals are the sum over its instruments (`Counts.total`)."""

    steps: int = 0
    dropped_inputs: int = 0
    jumps: int = 0
    reanchors: int = 0
    subdivisions: int = 0
    coarsenings: int = 0
    resets: int = 0
    grasps: int = 0
    slips: int = 0
    releases: int = 0

    @classmethod
    def total(cls, counts):
        """The field-by-field sum of `counts` (an iterable of Counts)."""
        out = cls()
        for c in counts:
            for f in fields(cls):
                setattr(out, f.name, getattr(out, f.name) + getattr(c, f.name))
        return out


@dataclass
class StepInfo:
    """What one haptic step did, for diagnostics, recording and the device's force model
    (`force_curve.model_of`): the contact it stepped, and (`node`, `grasped`, `armed`)
    the contact's coarse node, whether a grasp holds and whether a contact may start, as
    the step left them (a divergence reset ends the contact)."""

    contact: int = -1
    depth: float = 0.0
    rings: int = 0
    kh_scale: float = 1.0
    km_scale: float = 1.0
    event: str = ''
    cg_iterations: int = 0
    node: int = -1
    grasped: bool = False
    armed: bool = True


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


class Instrument:
    """One stylus on the tissue (see the module docstring)."""

    def __init__(self, name, filt, tracker, holder, chooser, ring_count):
        self.name = name
        self.filter, self.tracker, self.holder, self.chooser = filt, tracker, holder, chooser
        self.ring_count = ring_count
        self.tip = np.zeros(3)
        self.force = np.zeros(3)        # the reaction on this stylus at the last step [N]
        self.grasp = None               # a Grasp while the grasper holds
        self.counts = Counts()
        self.info = StepInfo()          # what its last step did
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


def make_instrument(name, coarse, normals, element_size, parts):
    """A new instrument on `coarse` (its rest vertex normals `normals`, element size [m]):
    its own filter, tracker, ring chooser and holder (its compiled calls then see the same
    arguments step after step). `parts`: 'filter' and 'tracker' (their keyword arguments),
    'contact' (`choices.CONTACTS`), 'spread', 'auto' (rings chosen per step), 'max_rings',
    and 'surfaces', the point contacts' shared surface cache (built once, ahead of
    contact)."""
    tracker = ContactTracker(coarse, normals, element_size, **parts['tracker'])
    holder = make_holder(parts['contact'], coarse, tracker, parts['spread'], element_size,
                         surfaces=parts['surfaces'])
    chooser = ring_choice.RingChooser(tracker.radius / element_size) if parts['auto'] \
        else None
    return Instrument(name, InputFilter(**parts['filter']), tracker, holder, chooser,
                      parts['max_rings'])


def check_force(value, key):
    """A force limit [N] > 0 (inf: none); InputError naming `key` otherwise."""
    try:
        force = float(value)
    except (TypeError, ValueError):
        raise InputError(f'{key} must be a force [N], got {value!r}') from None
    if math.isnan(force) or force <= 0.0:
        raise InputError(f'{key} must be a force > 0 [N] (inf: never slips), got {value!r}')
    return force


class Hands:
    """The instruments on one tissue, step after step: where each one's contact is (its
    tracker, and the configuration of every contact's area made current), one contact's
    hold, several (or a grasp) in one grouped held set (`merged.GroupedHolds`, its buffers
    kept here), a grasp closing and slipping.

    Parameters
    ----------
    instruments : list of Instrument
        The instruments (`make_instrument`).
    configs : configurations.ConfigurationCache
        The tissue's configurations, switched as the contacts come, move and go.
    table : configurations.TableScales
        The calibrated scales a contact's area takes at its depth.
    subdivides : bool
        Whether contacts subdivide (else no scales are looked up).
    tool_radius : float
        The ball's radius [m] (0: a point or node contact).
    grasp_max_force : float
        A grasp slips once its force exceeds this [N].
    """

    def __init__(self, instruments, configs, table, *, subdivides, tool_radius,
                 grasp_max_force):
        self.instruments, self.configs, self.table = instruments, configs, table
        self.subdivides = bool(subdivides)
        self.tool_radius, self.grasp_max_force = tool_radius, grasp_max_force
        self.merger = GroupedHolds()
        self.touching, self.key = [], ()   # the instruments in contact, their areas

    def track(self, inst, tip, element_size):
        """Update which node `inst`'s contact is at for `tip` (a grasp keeps it where it
        closed; the ring chooser follows, counting in element sizes `element_size` [m]);
        switch configurations; its event (counted)."""
        tracker, filt = inst.tracker, inst.filter
        before, count = tracker.node, inst.ring_count
        event = ''
        if inst.grasp is None:
            event, filt.armed = tracker.update(tip, filt.armed)
            if inst.chooser is not None:
                inst.ring_count = inst.chooser.follow(tracker, tip, element_size)
        if tracker.node != before or (tracker.node >= 0 and inst.ring_count != count):
            self.switch()
            if tracker.node < 0:    # ended (a move keeps what the contact holds)
                inst.holder.release()
                inst.force = np.zeros(3)
            elif tracker.node == before:
                event = event or 'resubdivide'     # another ring count at the same node
        if event:
            count_event(inst.counts, event)
        return event

    def switch(self):
        """The configuration of every instrument's contact current: one area, or the
        merged areas of several (`configurations.ConfigurationCache.switch_to`, its key a
        sorted tuple of distinct (coarse node, rings))."""
        self.touching = [j for j in self.instruments if j.touching]
        self.key = tuple(sorted({j.contact_key() for j in self.touching}))
        self.configs.switch_to(self.key)

    def release(self, inst):
        """End `inst`'s contact (and grasp) where it is, no impulse."""
        event = inst.tracker.release()
        if event:
            self.switch()
            count_event(inst.counts, event)
        inst.reset()     # the next contact's count is its own reach's

    def reset(self, armed):
        """No instrument touches nor holds; each filter reset to `armed`."""
        for inst in self.instruments:
            inst.reset(armed=armed)
        self.touching, self.key = [], ()

    def one(self, cfg, info, inst):
        """One step holding `inst`'s contact under its tip; fills `info`; the force [N]."""
        hold = inst.holder.hold(cfg, inst.tracker.node, inst.tip)
        info.depth = hold.depth
        if self.subdivides:
            info.kh_scale, info.km_scale = scales = self.table.at(hold, inst.ring_count)
            cfg.apply_scales(scales)
        inst.force = push_only(cfg.stepper.hold(hold.held), hold.normal)
        return inst.force

    def grasp(self, cfg, inst, closed):
        """`inst`'s grasper closed or opened in configuration `cfg`: the event ('grasp',
        'ungrasp' or '')."""
        if closed and inst.grasp is None and inst.touching:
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
        return event

    def all(self, cfg, info, inst):
        """One step holding every instrument that touches (several, or a grasp): each one's
        groups in one grouped held set, each contact's scales on its share of the area;
        each instrument's force its groups' reaction (pushing only, unless grasped). Fills
        `info` for `inst`, the one stepping; a grasp of it that pulls harder than
        `grasp_max_force` slips (event 'slip'). Returns `inst`'s force [N]."""
        touching = self.touching
        groups, owner, holds = [], [], []
        for j in touching:
            cached = j.held_cache
            if j is inst or cached is None or cached[0] is not cfg:
                mine, hold = groups_of(cfg, j)
                scales = self.table.at(hold, j.ring_count) if self.subdivides else None
                cached = (cfg, mine, hold, scales)
                if not self.tool_radius:
                    j.held_cache = cached
            _cfg, mine, hold, scales = cached
            owner.extend([len(holds)] * len(mine))
            groups.extend(mine)
            holds.append((hold, scales))
            if j is inst:
                info.depth = hold.depth
                if scales is not None:
                    info.kh_scale, info.km_scale = scales
        if self.subdivides:
            apply_shares(cfg, self.key, touching, [s for _h, s in holds])
        held, kept, ranges = self.merger.fill(groups)
        cfg.stepper.hold(held)
        forces = [None] * len(touching)
        for i, f in zip(kept, GroupedHolds.results(held, groups, kept, ranges)):
            k = owner[i]
            forces[k] = f if forces[k] is None else forces[k] + f
        for j, f, (hold, _s) in zip(touching, forces, holds):
            if f is None:              # all it holds another instrument holds: nothing here
                f = np.zeros(3)
            j.force = f if j.grasp is not None else push_only(f, hold.normal)
        if inst.grasp is not None and float(np.linalg.norm(inst.force)) > \
                self.grasp_max_force:
            inst.grasp = None
            inst.counts.slips += 1
            info.event = 'slip'
        return inst.force if inst.touching else np.zeros(3)


def groups_of(cfg, inst):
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


def count_event(counts, event):
    """An area event counted in an instrument's `counts`."""
    if event in ('subdivide', 'resubdivide'):
        counts.subdivisions += 1
    elif event == 'coarsen':
        counts.coarsenings += 1


def apply_shares(cfg, key, touching, scales):
    """Each contact's scales on its share of the area: one area (`key` of one contact)
    takes the first instrument's there; a merged one each contact's."""
    if cfg.owners is None:
        cfg.apply_scales(scales[0])
        return
    by_contact = {}
    for j, pair in zip(touching, scales):
        by_contact.setdefault(j.contact_key(), pair)
    cfg.apply_owner_scales([by_contact[c] for c in key])
