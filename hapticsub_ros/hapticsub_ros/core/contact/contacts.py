"""What the stylus tip holds, behind one interface: `hold(cfg, node, tip) -> Hold`.

- `NodeContact` ('node', the paper's): the contact node held at the tip's projection on its
  coarse normal line (a frictionless point: holding it at the tip itself would drag it
  sideways by up to L / sqrt(3) when the contact starts off-centre).
- `PointContact` ('point'): the point of the (subdivided) rest surface whose normal line
  passes through the tip, shared by its triangle's nodes with the normalised squared
  barycentric weights, held at the tip's depth times the spread s(|w|^2, x/L)
  (`point_spread.py`), so that the force stays continuous while the stylus slides.

Either way the result is a `model.Held` for the step, the depth [m] below the rest surface,
the normal the reaction is made unilateral along, and the coarse nodes whose calibrated
scales the area takes (with their weights).

`ContactTracker` decides which coarse node a contact is at: it starts below the coarse rest
surface near a node, moves to another node with hysteresis, and ends above the surface.
"""
from typing import NamedTuple

import numpy as np

from hapticsub_ros.core.choices import CONTACTS
from hapticsub_ros.core.contact.contact_geometry import PointFound, Surface, nearest_rest_node, \
    point_under
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.step.held import from_point
from hapticsub_ros.core.model import Held, fast, node_held

# The events a contact change makes (recorded in bags): with subdivision, and without.
EVENTS = {'start': ('subdivide', 'contact'), 'move': ('resubdivide', 'move'),
          'end': ('coarsen', 'release')}


class Hold(NamedTuple):
    """One step's contact: what is held, how deep, along which normal, at which scales."""

    held: object          # model.Held
    depth: float          # below the rest surface [m], >= 0
    normal: np.ndarray    # (3,) unit outward normal: the reaction only pushes along it
    scale_nodes: list     # [(weight, coarse node), ...]: whose table scales, blended


def push_only(force, normal):
    """The unilateral contact: the tissue pushes the stylus out, never pulls it in."""
    nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
    pull = float(force[0]) * nx + float(force[1]) * ny + float(force[2]) * nz
    return force - pull * normal if pull < 0.0 else force


class NodeContact:
    """The nearest node held on its normal line (see the module docstring)."""

    name = 'node'

    def __init__(self, coarse_normals):
        self.coarse_normals = coarse_normals
        self._held = node_held(0, np.zeros(3))   # its own, refilled every step

    def hold(self, cfg, node, tip):
        """The Hold of a contact at coarse `node` for `tip` (3,) [m] in `cfg`."""
        x, y, z = float(tip[0]), float(tip[1]), float(tip[2])
        rest = cfg.mesh.node_rest[node]
        normal = self.coarse_normals[node]
        rx, ry, rz = float(rest[0]), float(rest[1]), float(rest[2])
        nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
        along = (x - rx) * nx + (y - ry) * ny + (z - rz) * nz
        held = self._held
        held.nodes[0] = node
        held.target[:] = (rx + along * nx, ry + along * ny, rz + along * nz)
        return Hold(held, max(0.0, -along), normal, [(1.0, node)])

    def prepare(self, cfg, coarse_cfg, node):
        """Nothing to build ahead of a contact."""

    def release(self):
        """A contact ended or moved: nothing kept from step to step."""


class PointContact:
    """The surface point under the tip held (see the module docstring)."""

    name = 'point'

    def __init__(self, coarse, spread, element_size, surfaces=None):
        self.coarse = coarse
        self.spread = spread
        self.element_size = element_size
        # (contact node, configuration) -> (fine Surface, coarse Surface): a node's surface
        # in each configuration it is met in (its own area, or areas merged with others');
        # `surfaces` shares one such cache among the instruments on a tissue
        self._surfaces = {} if surfaces is None else surfaces
        self._buffers = {}     # node count -> its model.Held, refilled every step
        self._found = PointFound(np.zeros(3, dtype=np.int64), np.zeros(3), np.zeros(3))
        self._under, self._fill = fast(point_under), fast(from_point)
        self._tri_nodes = coarse.tri_nodes.tolist()

    def surfaces(self, cfg, node):
        """Where a contact at coarse `node` can lie: the triangles of `cfg`'s mesh, and of
        the coarse mesh, with a vertex within the longest coarse edge at `node`."""
        got = self._surfaces.get((node, cfg))
        if got is None:
            edges = self.coarse.edge_nodes
            at = (edges[:, 0] == node) | (edges[:, 1] == node)
            reach = float(self.coarse.edge_rest_length[at].max()) * (1.0 + 1e-9)
            centre = self.coarse.node_rest[node]
            tris = [np.nonzero((np.linalg.norm(m.node_rest - centre, axis=1) <= reach)[
                m.tri_nodes].any(axis=1))[0].astype(np.int64) for m in (cfg.mesh, self.coarse)]
            got = (Surface(cfg.mesh.node_rest, cfg.rest_normals(), cfg.mesh.tri_nodes, tris[0]),
                   Surface(self.coarse.node_rest, np.zeros((0, 3)), self.coarse.tri_nodes,
                           tris[1]))
            self._surfaces[node, cfg] = got
        return got

    def prepare(self, cfg, coarse_cfg, node):
        """Build the surfaces of a contact at `node` ahead of contact (none is searched out
        in the haptic loop); `coarse_cfg` when subdivision is off."""
        self.surfaces(cfg if cfg is not None else coarse_cfg, node)

    def release(self):
        """A contact ended or moved: nothing kept from step to step."""

    def hold(self, cfg, node, tip):
        """The Hold of a contact at coarse `node` for `tip` (3,) [m] in `cfg`."""
        fine, coarse = self.surfaces(cfg, node)
        found = self._found
        count, along, normal, tri, w2 = self._under(fine, coarse, tip, found)
        depth = max(0.0, -along)
        spread = self.spread(w2, depth / self.element_size)
        # Held at the depth under the tip, never above rest: between the coarse tangent
        # plane (which ends the contact) and a convex surface the point is not pulled out.
        held = self._buffers.get(count)
        if held is None:
            held = self._buffers[count] = Held(np.zeros(count, dtype=np.int64),
                                               np.zeros(count), np.zeros(3))
        self._fill(cfg.model.node_rest, found, normal, -spread * depth, held)
        blend = [(w, c) for w, c in zip(found.coarse_weights.tolist(), self._tri_nodes[tri])
                 if w > 0.0]
        return Hold(held, depth, normal, blend)


def make_contact(kind, coarse, coarse_normals, spread, element_size, surfaces=None):
    """The contact of `kind` (`choices.CONTACTS`); a point contact's surface cache is
    `surfaces` (shared by the instruments on a tissue) or its own."""
    if kind not in CONTACTS:
        raise InputError(f'contact must be one of {CONTACTS}, got {kind!r}')
    if kind == 'node':
        return NodeContact(coarse_normals)
    return PointContact(coarse, spread, element_size, surfaces)


class ContactTracker:
    """Which coarse node the contact is at (-1: none), from tip to tip.

    A contact starts near the surface only (the tip below the coarse rest surface at its
    nearest node, within `contact_range` element sizes of it): a tip that appears deep inside
    or far away (a first sample, a re-homed device) must not grab a node and fling it. It
    moves to another node once the tip is `switch_margin` L closer to that one, and ends when
    the tip is above the coarse rest surface at its node (measured from the coarse rest
    position: the smoothed rest position of a subdivided node, slightly below it on a curved
    surface, cannot make the contact chatter).
    """

    def __init__(self, coarse, coarse_normals, element_size, *, switch_margin, contact_range,
                 subdivides, radius=0.0):
        self.rest, self.normals = coarse.node_rest, coarse_normals
        self.margin = float(switch_margin) * element_size
        # A ball tool of `radius` [m]: the tip is its centre, its lowest point what touches.
        self.radius = float(radius)
        self.reach = float(contact_range) * element_size + self.radius
        self.kind = 0 if subdivides else 1      # which name of EVENTS
        self.node = -1

    def nearest(self, tip):
        """The coarse node whose rest position is nearest to `tip`, and its distance [m]."""
        node, dist, _ = nearest_rest_node(self.rest, tip, -1)
        return node, dist

    def depth(self, node, tip):
        """Penetration of `tip` (a ball's lowest point) below the coarse rest surface at
        `node` [m]."""
        r, n = self.rest[node], self.normals[node]
        return (r[0] - tip[0]) * n[0] + (r[1] - tip[1]) * n[1] + (r[2] - tip[2]) * n[2] + \
            self.radius

    def update(self, tip, armed):
        """(event or '', whether the tip may start a contact from now on) for `tip`; moves
        `self.node`. Without `armed` no contact starts; the tip re-arms once outside."""
        event = ''
        node, dist, d_cur = nearest_rest_node(self.rest, tip, self.node)
        if self.node < 0 and not armed:
            armed = self.depth(node, tip) <= 0.0 or dist > self.reach
        elif self.node < 0:
            if self.depth(node, tip) > 0.0 and dist <= self.reach:
                self.node = node
                event = EVENTS['start'][self.kind]
        else:
            if node != self.node and d_cur - dist > self.margin:
                self.node = node
                event = EVENTS['move'][self.kind]
            if self.depth(self.node, tip) <= 0.0:
                self.node = -1
                event = EVENTS['end'][self.kind]
        return event, armed

    def release(self):
        """End the contact, if any; its event or ''."""
        if self.node < 0:
            return ''
        self.node = -1
        return EVENTS['end'][self.kind]
