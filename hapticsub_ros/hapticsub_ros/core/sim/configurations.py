"""Mesh configurations of a simulator: the coarse mesh, and one subdivided configuration a
contact node, each built once and cached, so that a subdivision event costs a state
transfer.

A `Configuration` keeps its refinement's constants as they were built (`base`, never
written) and steps a model whose subdivided area carries the calibrated scales
(`apply_scales`: K'h = s_h Kh on the area's nodes, K'm = s_m Km on its edges, written into
the configuration's own constant arrays). Its state (positions, velocities, warm start) is
its own; `ConfigurationCache.switch` moves the state from one configuration to the next
(`subdivision.transfer_state`).
"""
import numpy as np

from hapticsub_ros.core.contact.ball import footprint
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.model import tissue_state
from hapticsub_ros.core.surface.subdivision import coarse_refinement, identity_refinement, refine, \
    transfer_state


class Configuration:
    """One configuration: its refinement, its model and state, and its stepper."""

    def __init__(self, refinement, *, h, method, scale_bound, active_tol):
        self.refinement = refinement
        self.mesh = refinement.mesh          # rest geometry and the built constants
        self.base = self.mesh.model()
        self.model = self.base._replace(node_kh=self.base.node_kh.copy(),
                                        edge_km=self.base.edge_km.copy())
        self.state = tissue_state(self.model, self.mesh.node_pos, self.mesh.node_vel)
        # Method and sub-steps for the stiffest constants the table can ask for.
        stiffest = self.scaled_model(*scale_bound) if len(refinement.area_nodes) else None
        self.stepper = Stepper.on(self.model, self.state, h, method=method,
                                  active_tol=active_tol, stiffest=stiffest)
        self.scales = (1.0, 1.0)
        self.normals = None                  # rest vertex normals, made on first use
        # Several contacts' merged area: each contact's share (`merged.area_owners`) and
        # the scales it carries now; None for one contact's (or no) area.
        self.owners = None
        self.owner_scales = None

    def _scaled_into(self, kh_scale, km_scale, node_kh, edge_km):
        ref = self.refinement
        node_kh[ref.area_nodes] = kh_scale * ref.coarse_kh[ref.area_nodes]
        edge_km[ref.area_edges] = km_scale * ref.coarse_km

    def scaled_model(self, kh_scale, km_scale):
        """A new model with the area's constants scaled (the configuration's own is not
        touched)."""
        kh, km = self.base.node_kh.copy(), self.base.edge_km.copy()
        self._scaled_into(kh_scale, km_scale, kh, km)
        return self.base._replace(node_kh=kh, edge_km=km)

    def apply_scales(self, scales):
        """Step with K'h / Kh, K'm / Km = `scales` in the subdivided area from now on."""
        if scales != self.scales:
            self._scaled_into(scales[0], scales[1], self.model.node_kh, self.model.edge_km)
            self.scales = scales

    def apply_owner_scales(self, scales):
        """Step with each contact's (K'h / Kh, K'm / Km) = scales[c] on its share of a
        merged area (`owners`) from now on."""
        model = self.model
        for c, pair in enumerate(scales):
            if pair != self.owner_scales[c]:
                nodes, kh0, edges, km0 = self.owners[c]
                model.node_kh[nodes] = pair[0] * kh0
                model.edge_km[edges] = pair[1] * km0
                self.owner_scales[c] = pair

    def rest_normals(self):
        """(N, 3) unit rest vertex normals of this configuration."""
        if self.normals is None:
            self.normals = self.mesh.vertex_normals()
        return self.normals

    def to_rest(self):
        """Every node at rest, still; every node in the next step's active set."""
        self.state.node_pos[:] = self.mesh.node_rest
        self.state.node_vel[:] = 0.0
        self.state.node_relax[:] = 0.0
        self.stepper.wake_all()


class ConfigurationCache:
    """Builds the configuration of a contact at a coarse node once, and switches between
    them. With rings = 0 the coarse mesh is the only configuration. With a ball tool of
    `footprint_radius` R [m] the rings are counted from the ball's footprint at the node
    (`ball.footprint`: the coarse nodes within R of it), so that the subdivided area holds
    every node the ball touches."""

    def __init__(self, coarse, topology, rings, *, h, method, scale_bound, active_tol,
                 footprint_radius=0.0):
        self.coarse, self.topology, self.rings = coarse, topology, int(rings)
        self.footprint_radius = float(footprint_radius)
        self._options = dict(h=h, method=method, scale_bound=scale_bound,
                             active_tol=active_tol)
        self._built = {}
        self.current = self.get(-1)

    def get(self, node, rings=None):
        """The configuration of a contact at coarse `node` (-1: none) with `rings` rings
        (default the cache's: its largest count)."""
        rings = self.rings if rings is None else int(rings)
        key = (node, rings) if self.rings and node >= 0 else -1
        cfg = self._built.get(key)
        if cfg is None:
            if self.rings == 0:
                ref = identity_refinement(self.coarse)
            elif key == -1:
                ref = coarse_refinement(self.coarse, self.topology)
            else:
                ref = refine(self.coarse, self.topology,
                             self.topology.ring_triangles(self._held(node), rings))
            cfg = self._built[key] = Configuration(ref, **self._options)
        return cfg

    def get_many(self, contacts):
        """The configuration of several contacts, `contacts` a sorted tuple of distinct
        (coarse node, rings): the union of their areas subdivided once, each contact's
        share of it known (`Configuration.owners`)."""
        from hapticsub_ros.core.sim.merged import area_owners
        key = ('many', contacts)
        cfg = self._built.get(key)
        if cfg is None:
            mask = np.zeros(len(self.topology.faces), dtype=bool)
            for node, rings in contacts:
                mask |= self.topology.ring_triangles(self._held(node), rings)
            cfg = Configuration(refine(self.coarse, self.topology, mask), **self._options)
            singles = [self.get(node, rings).refinement for node, rings in contacts]
            rest = self.coarse.node_rest[[node for node, _ in contacts]]
            cfg.owners = area_owners(cfg.refinement, singles, rest)
            cfg.owner_scales = [(1.0, 1.0)] * len(contacts)
            self._built[key] = cfg
        return cfg

    def precompute(self, nodes, counts, holders):
        """Build the configurations of contacts at `nodes` with each ring count of
        `counts`, and each of `holders`' contact surfaces in them (`prepare`)."""
        for node in nodes:
            for rings in counts:
                cfg = self.get(int(node), rings)
                if node >= 0:
                    for holder in holders:
                        holder.prepare(cfg if self.rings else None, self.get(-1), int(node))

    def _held(self, node):
        """The coarse nodes the rings of a contact at `node` are counted from."""
        return footprint(self.coarse, node, self.footprint_radius) \
            if self.footprint_radius else node

    def switch_to(self, contacts):
        """Make the configuration of `contacts` (a sorted tuple of distinct (node, rings);
        empty: none) current, its state moved from the one before."""
        if len(contacts) > 1 and self.rings:
            return self._move_to(self.get_many(contacts))
        return self.switch(*contacts[0]) if contacts else self.switch(-1)

    def switch(self, node, rings=None):
        """Make the configuration of `node` (with `rings`) current, its state moved from the
        one before."""
        return self._move_to(self.get(node, rings))

    def _move_to(self, new):
        old = self.current
        if new is not old:
            transfer_state(old.refinement, old.mesh, new.refinement, new.mesh,
                           (old.state.node_relax, new.state.node_relax))
            new.stepper.wake_all()
            self.current = new
        return new

    def reset(self):
        """The coarse configuration current, every configuration at rest (a merged one's
        shares at unit scales)."""
        self.current = self.get(-1)
        for cfg in self._built.values():
            cfg.to_rest()
            if cfg.owners is not None:
                cfg.apply_owner_scales([(1.0, 1.0)] * len(cfg.owners))

    def __len__(self):
        return len(self._built)

    def values(self):
        """The configurations built so far."""
        return self._built.values()


class TableScales:
    """The calibrated table's K'h / Kh, K'm / Km for a contact (`contacts.Hold`), at its
    depth, blended over the hold's coarse nodes (each node's valence table and factor): two
    configurations that hand a point contact over then use the same constants."""

    def __init__(self, scales, valence, element_size):
        self.scales, self.valence, self.element_size = scales, valence, element_size

    def at(self, hold, rings):
        """(K'h / Kh, K'm / Km) for `hold` with `rings` rings."""
        x = hold.depth / self.element_size
        blend = hold.scale_nodes
        if len(blend) == 1 and blend[0][0] == 1.0:
            c = blend[0][1]
            return self.scales(rings, x, int(self.valence[c]), node=c)
        kh = km = 0.0
        for w, c in blend:
            a, b = self.scales(rings, x, int(self.valence[c]), node=c)
            kh += w * a
            km += w * b
        return kh, km
