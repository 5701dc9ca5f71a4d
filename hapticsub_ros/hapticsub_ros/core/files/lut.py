"""The calibrated look-up table at run time: K'h / Kh and K'm / Km at the contact depth.

Interpolation is piecewise linear in x / L between grid points. Its error is second order:
|e| <= (dx^2 / 8) max |s''| for a scale curve s(x/L) on a grid of spacing dx; on the shipped
tables (dx = 0.02) the force error between grid points is measured by
`test_calibration.py::test_force_between_grid_points_within_one_percent`. Outside the grid
the first or last entry is used (clamped) and the clamp is counted.
"""
from bisect import bisect_right

import numpy as np

from hapticsub_ros.core.files.config import ConfigError
from hapticsub_ros.core.errors import shown


def interp(xp, fp, x):
    """np.interp(x, xp, fp) for one float on Python lists: the same arithmetic (so the
    same bits), without numpy's per-call overhead (about 1.5 us a call, 3 calls a step)."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    j = bisect_right(xp, x) - 1
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j]) + fp[j]


def table_inputs(coarse, tissue, contact_node, rings, grid, ratio):
    """What a scene's table depends on, as its `inputs` key: the mesh (Mesh.fingerprint: its
    triangles and rest positions), the constants Kh and Km [N/m], the ratio q = K'm / K'h,
    the contact node, the ring counts and the x / L grid, and a stiffening tissue's b_h and
    b_m (`laws.py`; relaxation leaves the elastic table as it is), with a hash of them all."""
    import hashlib
    import json
    items = {'mesh': coarse.fingerprint(), 'home_stiffness': float(tissue.home_stiffness),
             'mesh_stiffness': float(tissue.mesh_stiffness), 'ratio_km_over_kh': float(ratio),
             'contact_node': int(contact_node), 'rings': [int(k) for k in rings],
             'grid_points': int(len(grid)),
             'grid_range': [float(grid[0]), float(grid[-1])]}
    items.update(law_inputs(tissue))
    digest = hashlib.sha256(json.dumps(items, sort_keys=True).encode()).hexdigest()[:16]
    return dict(items, fingerprint=digest)


STALE_NAMES = {'mesh': 'the mesh', 'home_stiffness': 'home_stiffness [N/m]',
               'mesh_stiffness': 'mesh_stiffness [N/m]', 'contact_node': 'the contact node',
               'home_stiffening': 'home_stiffening [1/m]',
               'mesh_stiffening': 'mesh_stiffening'}


LAW_KEYS = ('home_stiffening', 'mesh_stiffening')   # absent from a linear table: 0


def law_inputs(tissue):
    """A stiffening tissue's b_h and b_m as table inputs (`LAW_KEYS`); none for a linear
    tissue, whose inputs stay as they always were."""
    law = getattr(tissue, 'law', None)
    if law is None or law.linear:
        return {}
    return dict(zip(LAW_KEYS, (float(law.home_b), float(law.mesh_b))))

#: A ball's R / L matches a calibrated radius within this relative tolerance.
RADIUS_RTOL = 1e-6


class StaleTable(ConfigError):
    """The table was calibrated for other inputs than the scene and tissue in use."""


class LookupTable:
    """Run-time look-up of the subdivided area's spring constants.

    Parameters
    ----------
    table : config.LutTable
        Grid and scales per ring count.
    source : str
        Where the table came from (for error messages).
    """

    def __init__(self, table, *, source='table'):
        self.table = table
        self.source = source
        self.grid = np.asarray(table.x_over_l, dtype=np.float64)
        self.kh = {k: np.asarray(v, dtype=np.float64) for k, v in table.kh_scale.items()}
        self.km = {k: np.asarray(v, dtype=np.float64) for k, v in table.km_scale.items()}
        # Tables for contact nodes of other valences (a valence-5 pole and the valence-6
        # nodes around it need different constants); the main table serves the rest.
        self.classes = {v: ({k: np.asarray(a) for k, a in kh.items()},
                            {k: np.asarray(a) for k, a in km.items()})
                        for v, (kh, km) in table.by_valence.items()}
        # Per-node factors (curved meshes: nodes of one valence are not alike), on their own
        # coarser grid; a node without one uses its class table as it is.
        self.node_grid = None if table.node_x_over_l is None else \
            np.asarray(table.node_x_over_l, dtype=np.float64)
        self.by_node = {k: {n: np.asarray(a, dtype=np.float64) for n, a in per.items()}
                        for k, per in table.by_node.items()}
        # Python lists for the per-step look-up (see interp).
        self._grid = self.grid.tolist()
        self._tables = {v: ({k: a.tolist() for k, a in kh.items()},
                            {k: a.tolist() for k, a in km.items()})
                        for v, (kh, km) in self.classes.items()}
        self._main = ({k: a.tolist() for k, a in self.kh.items()},
                      {k: a.tolist() for k, a in self.km.items()})
        self._node_grid = None if self.node_grid is None else self.node_grid.tolist()
        self._factors = {k: {n: a.tolist() for n, a in per.items()}
                         for k, per in self.by_node.items()}
        self.clamped_low = 0
        self.clamped_high = 0
        self.lookups = 0

    @property
    def rings(self):
        """Ring counts the table holds."""
        return sorted(self.kh)

    def bound(self, rings):
        """Largest (K'h / Kh, K'm / Km) the table can return for `rings`."""
        tables = [(self.kh, self.km)] + list(self.classes.values())
        factor = max([1.0] + [float(a.max()) for a in self.by_node.get(rings, {}).values()])
        return (factor * max(float(kh[rings].max()) for kh, _ in tables if rings in kh),
                factor * max(float(km[rings].max()) for _, km in tables if rings in km))

    def __call__(self, rings, x_over_l, valence=None, node=None):
        """(K'h / Kh, K'm / Km) at depth x / L, interpolated linearly, clamped to the grid;
        from the table of the contact node's valence when the file has one, times the
        node's own factor when the file has one for `node` (a coarse node index)."""
        kh_t, km_t = self._tables.get(valence, self._main)
        if rings not in kh_t:
            raise ConfigError(f'{self.source}: no table for {rings} rings '
                              f'(has {self.rings})')
        self.lookups += 1
        x = float(x_over_l)
        grid = self._grid
        if x < grid[0]:
            self.clamped_low += 1
        elif x > grid[-1]:
            self.clamped_high += 1
        kh = interp(grid, kh_t[rings], x)
        km = interp(grid, km_t[rings], x)
        factors = self._factors.get(rings)
        if factors and node in factors:
            c = interp(self._node_grid, factors[node], x)
            return kh * c, km * c
        return kh, km

    def check_mesh(self, mesh):
        """Raise ConfigError when the node factors belong to another mesh than `mesh` (their
        node indices would land on the wrong nodes)."""
        if self.by_node and self.table.node_mesh != mesh.fingerprint():
            raise ConfigError(
                f"{self.source}: key 'node_corrections.mesh_fingerprint' is "
                f'{self.table.node_mesh}, the scene\'s mesh is {mesh.fingerprint()}: the '
                'table was calibrated on another mesh (recalibrate the tissue on this scene)')
        for rings, per in sorted(self.by_node.items()):
            beyond = sorted(n for n in per if not 0 <= n < mesh.n_nodes)
            if beyond:   # a hand-edited file: its fingerprint matches, a node does not
                raise ConfigError(
                    f"{self.source}: key 'node_corrections.ring{rings}.node_{beyond[0]}' "
                    f'names no node of the mesh (0..{mesh.n_nodes - 1})')

    def check_inputs(self, coarse, tissue, scene, *, command=None):
        """Raise StaleTable, naming what changed and the command that refreshes the table,
        when it was calibrated on another mesh, other constants or another contact node
        than `coarse`, `tissue` and `scene`'s. A table without an `inputs` key (written
        before they were recorded) is returned as False: it cannot be checked."""
        inputs = getattr(self.table, 'inputs', None) or {}
        if not inputs:
            return False
        now = {'mesh': coarse.fingerprint(), 'home_stiffness': float(tissue.home_stiffness),
               'mesh_stiffness': float(tissue.mesh_stiffness),
               'contact_node': int(scene.contact_node)}
        now.update({k: 0.0 for k in LAW_KEYS if k in inputs})   # stiffening taken away
        now.update(law_inputs(tissue))

        def was(key):   # a linear table's stiffening is 0
            return inputs.get(key, 0.0 if key in LAW_KEYS else None)
        changed = [f'{STALE_NAMES[k]} {shown(was(k))} -> {shown(v)}' for k, v in now.items()
                   if was(k) != v]
        if changed:
            mode = self.table.provenance.get('ratio_mode')
            raise StaleTable(
                f"{self.source}: the table is stale (key 'inputs'): it was calibrated for "
                f"other inputs ({'; '.join(changed)}); refresh it with: "
                f"{command or refresh_command(tissue, scene, dict(inputs, ratio_mode=mode))}")
        return True

    def without_node_factors(self):
        """This table for another mesh of the same element size (the class tables only)."""
        import dataclasses
        return type(self)(dataclasses.replace(self.table, node_x_over_l=None, by_node={},
                                              node_mesh=''), source=self.source)

    def for_ball(self, ratio, rings, command):
        """The table of a ball tool of R / L = `ratio` (a LookupTable of the radius's
        tables, `ball.radius_<i>`); a ConfigError naming the key and `command` (what
        calibrates it) when the file has none for that radius (within RADIUS_RTOL) or for
        `rings` (a count, or the counts `rings: auto` takes). Radii between calibrated ones are not interpolated: the scales change
        with R where the ball's footprint meets another ring of fine nodes, and a table
        interpolated linearly in R / L between 1/3, 2/3, 1 and 1.5 missed the coarse force by
        3-31% (docs/benchmarks/ball.md); a radius of its own calibrates in seconds."""
        radii = sorted(self.table.by_radius)
        where = f"{self.source}: key 'ball"
        match = [r for r in radii if abs(r - ratio) <= RADIUS_RTOL * max(1.0, ratio)]
        if not match:
            have = f"calibrated for R/L = {', '.join(f'{r:.4g}' for r in radii)}" if radii \
                else 'none calibrated'
            raise ConfigError(f"{where}.radius_over_l' has no table for a ball of R/L = "
                              f'{ratio:.4g} ({have}); make it with: {command}')
        i = radii.index(match[0]) + 1
        kh, km, by_valence = self.table.by_radius[match[0]]
        for k in [rings] if isinstance(rings, int) else rings:
            if k not in kh:
                raise ConfigError(f"{where}.radius_{i}.ring{k}_kh_scale' is missing (R/L = "
                                  f'{match[0]:.4g}); make it with: {command}')
        import dataclasses
        return LookupTable(dataclasses.replace(
            self.table, kh_scale=kh, km_scale=km, by_valence=by_valence, by_node={},
            node_x_over_l=None, by_radius={}), source=f'{self.source}.ball.radius_{i}')

    @classmethod
    def for_scene(cls, tissue, scene_name):
        """The table a tissue holds for a scene, or a ConfigError naming file and key."""
        if scene_name not in tissue.lut:
            raise ConfigError(f"{tissue.path}: key 'lut.{scene_name}' is missing: the tissue "
                              f"'{tissue.name}' is not calibrated for scene '{scene_name}' "
                              f"(run: hapticsub calibrate --tissue {tissue.name} "
                              f"--scene {scene_name})")
        return cls(tissue.lut[scene_name], source=f'{tissue.path}: lut.{scene_name}')


def ball_table(lut, coarse, tissue, scene, radius, rings):
    """The tissue's table for a ball of `radius` [m] on `scene` with `rings` (a count or
    counts: `LookupTable.for_ball`), checked against the inputs it was calibrated for; a
    ConfigError naming the command that makes it when there is none."""
    ratio = radius / coarse.element_size()
    inputs = dict(lut.table.inputs or {}, ratio_mode=lut.table.provenance.get('ratio_mode'))
    command = refresh_command(tissue, scene, inputs) + ' --tool-radius ' + ' '.join(
        [f'{r:.12g}L' for r in sorted(lut.table.by_radius)] + [f'{radius:g}'])
    ball = lut.for_ball(ratio, rings, command)
    recorded = lut.table.ball_inputs.get('point_fingerprint')
    if recorded != (lut.table.inputs or {}).get('fingerprint'):
        raise StaleTable(f"{lut.source}: key 'ball.inputs.point_fingerprint' is "
                         f'{shown(recorded)}: the ball tables were calibrated for other inputs '
                         f'than the point table; refresh them with: {command}')
    return ball


def refresh_command(tissue, scene, inputs):
    """The `hapticsub calibrate` command that recomputes a table with the same ring counts
    and grid."""
    import shlex
    cmd = ['hapticsub', 'calibrate', '--tissue', tissue.path or tissue.name, '--scene',
           scene.path if getattr(scene, 'path', '') else scene.name]
    # Values of the file's `inputs`: only those of the right type are used (anything else
    # from a hand-edited file is left to the command's defaults, never printed whole).
    rings = inputs.get('rings')
    if isinstance(rings, list) and all(type(k) is int for k in rings) and rings != [1, 2, 3]:
        cmd += ['--rings'] + [str(k) for k in rings]
    points = inputs.get('grid_points')
    if type(points) is int and points != 50:
        cmd += ['--points', str(points)]
    ratio = inputs.get('ratio_mode')
    if isinstance(ratio, str) and ratio and ratio != 'paper':
        cmd += ['--ratio', ratio]
    return ' '.join(shlex.quote(c) for c in cmd)
