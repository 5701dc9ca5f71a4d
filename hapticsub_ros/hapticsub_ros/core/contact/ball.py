"""A ball-tipped tool: the stylus pose is the centre c of a ball of radius R [m].

The tissue is pushed out of the ball, frictionless and unilateral: every surface node the
ball would enter is held on the ball's surface, free to slide along it, and a node is
released as soon as it no longer pushes on the ball (`held.reaction`'s p_k <= 0). Within a
step the ball's surface at node k is its tangent plane, n_k . x = n_k . c + R with
n_k = (x_k - c) / |x_k - c| taken where the node is at the step's start (`model.Held`'s
ball form; the step moves a node by micrometres, so the plane and the sphere differ by
(step / R)^2). The reaction is the sum of the nodes' pushes; the contact's depth is how far
the ball's lowest point lies below the rest surface at the contact node,
n . (s - c) + R for the node's rest position s and outward normal n.

Nothing here imports ROS; the kernel `in_ball` runs every haptic step (one pass over the
configuration's nodes).
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core.contact.contacts import Hold, make_contact
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.model import GOAL, PUSH, ball_held, fast
from hapticsub_ros.core.springs import FAST

#: A node this close outside the ball counts as touching it [m] (held nodes sit on their
#: tangent planes, (slide)^2 / 2R outside the sphere; after a configuration switch the last
#: step's set is not known, only where the nodes are).
SLACK = 1e-6


def check_radius(radius, key='tool.radius'):
    """The radius [m] as a float; InputError naming `key` when negative or not finite."""
    try:
        value = float(radius)
    except (TypeError, ValueError):
        raise InputError(f'{key} must be a number [m], got {radius!r}') from None
    if not math.isfinite(value) or value < 0.0:
        raise InputError(f'{key} must be a finite radius >= 0 [m], got {radius!r}')
    return value


@nb.njit(**FAST)
def in_ball(pos, rest_normals, centre, radius, last_nodes, last_planes, nodes, normals):
    """The nodes the ball holds this step, into `nodes` / `normals` (capacity N); returns
    their count. Held: every node inside the ball (within SLACK of its surface: a node that
    slid along its tangent plane lies just outside), and every node of the last step's set
    (`last_nodes`, with its planes) that still pushes on it (p > 0). A node at the centre
    itself takes the inward rest normal."""
    count = 0
    reach = radius + SLACK
    r2 = reach * reach
    for i in range(pos.shape[0]):
        dx, dy, dz = pos[i, 0] - centre[0], pos[i, 1] - centre[1], pos[i, 2] - centre[2]
        d2 = dx * dx + dy * dy + dz * dz
        keep = d2 < r2
        if not keep:
            for k in range(last_nodes.shape[0]):
                if last_nodes[k] == i:
                    keep = last_planes[k, PUSH] > 0.0
                    break
        if not keep:
            continue
        d = np.sqrt(d2)
        nodes[count] = i
        if d > 1e-12 * (radius + 1e-300):
            normals[count, 0], normals[count, 1], normals[count, 2] = dx / d, dy / d, dz / d
        else:
            for c in range(3):
                normals[count, c] = -rest_normals[i, c]
        count += 1
    return count


def footprint(coarse, node, radius):
    """Coarse nodes whose rest position lies within `radius` [m] of `node`'s (the node
    itself included): what a ball centred over the node touches when pressed to its radius,
    the set the subdivided area's rings are counted from."""
    dist = np.linalg.norm(coarse.node_rest - coarse.node_rest[node], axis=1)
    nodes = np.flatnonzero(dist < radius)
    return np.union1d(nodes, [int(node)]).astype(np.int64)


class BallContact:
    """The ball's contact behind the contacts' interface: `hold(cfg, node, tip)`. Its depth
    is the tracker's (`contacts.ContactTracker` of the ball's radius)."""

    name = 'ball'

    def __init__(self, tracker):
        self.tracker = tracker
        self.radius = check_radius(tracker.radius)
        self._in_ball = fast(in_ball)
        self._last = None      # (configuration, its last step's held set) during a contact
        self._scratch = {}     # node count -> (nodes, normals) buffers
        self._buffers = {}     # held node count -> its model.Held

    def _last_held(self, cfg):
        """The held set of the contact's last step as (nodes, planes) in `cfg`'s node ids,
        or None: across a configuration switch the nodes are carried by their keys
        (subdivision.Refinement.keys), so that a node sliding on its tangent plane, more
        than SLACK outside the sphere, is held on the first step of the new configuration
        too (dropping it for that step halved the force, measured)."""
        if self._last is None:
            return None
        old, held = self._last
        if old is cfg:
            return held.nodes, held.planes
        keys, new_keys = old.refinement.keys[held.nodes], cfg.refinement.keys
        at = np.minimum(np.searchsorted(new_keys, keys), len(new_keys) - 1)
        found = new_keys[at] == keys
        return at[found].astype(np.int64), held.planes[found]

    def hold(self, cfg, node, tip):
        """The Hold of the ball centred at `tip` (3,) [m] in `cfg`, at coarse `node`."""
        pos = cfg.state.node_pos
        n = pos.shape[0]
        scratch = self._scratch.get(n)
        if scratch is None:
            scratch = self._scratch[n] = (np.zeros(n, dtype=np.int64), np.zeros((n, 3)))
        centre = np.asarray(tip, dtype=np.float64)
        last = self._last_held(cfg)
        last_nodes, last_planes = last if last is not None else \
            (scratch[0][:0], np.zeros((0, 6)))
        count = self._in_ball(pos, cfg.rest_normals(), centre, self.radius, last_nodes,
                              last_planes, scratch[0], scratch[1])
        held = self._buffers.get(count)   # its own: instruments share a configuration
        if held is None:
            held = self._buffers[count] = ball_held(count)
        held.nodes[:] = scratch[0][:count]
        planes = held.planes
        planes[:, :3] = scratch[1][:count]
        planes[:, GOAL] = planes[:, :3] @ centre + self.radius
        self._last = (cfg, held)
        depth = self.tracker.depth(node, centre)
        return Hold(held, max(0.0, depth), self.tracker.normals[node], [(1.0, node)])

    def held_nodes(self, cfg):
        """The nodes the ball held in `cfg`'s last step (node ids of its mesh)."""
        last = self._last
        return [] if last is None or last[0] is not cfg else last[1].nodes.tolist()

    def prepare(self, cfg, coarse_cfg, node):
        """Nothing to build ahead of a contact."""

    def release(self):
        """The contact ended: the next one starts from what is inside the ball."""
        self._last = None


def make_holder(kind, coarse, tracker, spread, element_size, surfaces=None):
    """What the tip holds: a ball when the tracker's radius is > 0, else the contact of
    `kind` (`contacts.make_contact`, a point contact's surface cache `surfaces`)."""
    if tracker.radius:
        return BallContact(tracker)
    return make_contact(kind, coarse, tracker.normals, spread, element_size, surfaces)
