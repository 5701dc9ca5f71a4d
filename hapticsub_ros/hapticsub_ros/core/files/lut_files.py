"""The calibrated tables of a tissue file (`lut.<scene>`, docs/calibration.md): their
parsed form and the checks of each key, the file and the key named in every error."""
from dataclasses import dataclass, field

import numpy as np

from hapticsub_ros.core.files.config_keys import ConfigError, get_key, index_in


@dataclass
class LutTable:
    """One calibrated table: K'h / Kh and K'm / Km against x / L for each ring count."""

    x_over_l: np.ndarray
    kh_scale: dict
    km_scale: dict
    provenance: dict = field(default_factory=dict)
    by_valence: dict = field(default_factory=dict)  # valence -> (kh_scale, km_scale)
    # Per-node corrections: rings -> {coarse node: factor on the grid node_x_over_l}, the
    # node's own K'h / Kh over its class table's (K'm / Km scales alike: q is fixed).
    node_x_over_l: np.ndarray = None
    by_node: dict = field(default_factory=dict)
    node_mesh: str = ''  # Mesh.fingerprint() of the mesh the node factors belong to
    inputs: dict = field(default_factory=dict)  # what it was calibrated for (lut.table_inputs)
    # A ball tool's tables (key `ball`): R / L -> (kh_scale, km_scale, by_valence) on the
    # same x / L grid, and what they were calibrated for (their `inputs`, with the radii).
    by_radius: dict = field(default_factory=dict)
    ball_inputs: dict = field(default_factory=dict)
    ball_provenance: dict = field(default_factory=dict)


def _parse_rings(path, where, table, n_grid):
    """{rings: kh_scale}, {rings: km_scale} of the ringK_kh_scale / ringK_km_scale keys."""
    kh, km = {}, {}
    for key in table:
        if isinstance(key, str) and key.startswith('ring') and key.endswith('_kh_scale'):
            k = index_in(key[4:-9])
            if not k:
                raise ConfigError(f"{path}: key '{where}{key}' names no ring count")
            kh[k] = get_key(path, table, key, list, where=where)
            km[k] = get_key(path, table, f'ring{k}_km_scale', list, where=where)
            for name, arr in ((key, kh[k]), (f'ring{k}_km_scale', km[k])):
                if len(arr) != n_grid:
                    raise ConfigError(f"{path}: key '{where}{name}' has {len(arr)} entries, "
                                      f"the grid has {n_grid}")
                if (arr <= 0).any():
                    raise ConfigError(f"{path}: key '{where}{name}' must be > 0 everywhere, "
                                      f"got {arr.min():g}")
    if not kh:
        raise ConfigError(f"{path}: key '{where}ring1_kh_scale' (or another ring count) "
                          'is missing')
    return kh, km


def parse_lut(path, where, table):
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: key '{where[:-1]}' must be a mapping")
    grid = get_key(path, table, 'x_over_l', list, where=where)
    if (grid <= 0).any() or (np.diff(grid) <= 0).any():
        bad = int(np.argmax(np.concatenate([[grid[0] <= 0], np.diff(grid) <= 0])))
        raise ConfigError(f"{path}: key '{where}x_over_l' must be positive and strictly "
                          f"increasing (entry {bad} = {grid[bad]:g} breaks it)")
    kh, km, by_valence = _parse_scales(path, where, table, len(grid))
    by_radius, ball_inputs, ball_prov = _parse_ball(path, f'{where}ball.', table.get('ball'),
                                                    len(grid))
    node_grid, by_node, node_mesh = _parse_node_corrections(path, where, table, kh)
    prov = table.get('provenance', {})
    inputs = get_key(path, table, 'inputs', dict, required=False, default={}, where=where)
    for key in ('mesh', 'fingerprint'):
        if inputs and not isinstance(inputs.get(key), str):
            raise ConfigError(f"{path}: key '{where}inputs.{key}' must be a string")
    return LutTable(grid, kh, km, prov if isinstance(prov, dict) else {}, by_valence,
                    node_grid, by_node, node_mesh, dict(inputs), by_radius, ball_inputs,
                    ball_prov)


def _parse_scales(path, where, table, n_grid):
    """The ring tables of `table` and its `by_valence` classes: (kh, km, by_valence)."""
    kh, km = _parse_rings(path, where, table, n_grid)
    by_valence = {}
    classes = get_key(path, table, 'by_valence', dict, required=False, default={}, where=where)
    for key, sub in classes.items():
        valence = index_in(key[8:]) if isinstance(key, str) and key.startswith('valence_') \
            else None
        if valence is None:
            raise ConfigError(f"{path}: key '{where}by_valence.{key}' must be valence_<N>")
        if not isinstance(sub, dict):
            raise ConfigError(f"{path}: key '{where}by_valence.{key}' must be a mapping")
        by_valence[valence] = _parse_rings(path, f'{where}by_valence.{key}.', sub, n_grid)
    return kh, km, by_valence


def _parse_ball(path, where, ball, n_grid):
    """The ball tool's tables: `radius_over_l` (increasing, > 0) and one `radius_<i>`
    table (i = 1, 2, ...) per entry; ({R / L: (kh, km, by_valence)}, inputs, provenance)."""
    if ball is None:
        return {}, {}, {}
    if not isinstance(ball, dict):
        raise ConfigError(f"{path}: key '{where[:-1]}' must be a mapping")
    radii = get_key(path, ball, 'radius_over_l', list, where=where)
    if (radii <= 0).any() or (np.diff(radii) <= 0).any():
        raise ConfigError(f"{path}: key '{where}radius_over_l' must be positive and strictly "
                          'increasing')
    out = {}
    for i, ratio in enumerate(radii, 1):
        sub = get_key(path, ball, f'radius_{i}', dict, where=where)
        out[float(ratio)] = _parse_scales(path, f'{where}radius_{i}.', sub, n_grid)
    prov = ball.get('provenance', {})
    inputs = get_key(path, ball, 'inputs', dict, required=False, default={}, where=where)
    return out, dict(inputs), dict(prov) if isinstance(prov, dict) else {}


def _parse_node_corrections(path, where, table, kh):
    """(grid, {rings: {node: factors}}, mesh fingerprint) of the optional
    `node_corrections` mapping."""
    doc = get_key(path, table, 'node_corrections', dict, required=False, default=None,
                  where=where)
    if doc is None:
        return None, {}, ''
    w = f'{where}node_corrections.'
    fingerprint = get_key(path, doc, 'mesh_fingerprint', str, where=w)
    grid = get_key(path, doc, 'x_over_l', list, where=w)
    if len(grid) < 2 or (grid <= 0).any() or (np.diff(grid) <= 0).any():
        raise ConfigError(f"{path}: key '{w}x_over_l' must hold at least 2 positive, "
                          'strictly increasing values')
    out = {}
    for key, nodes in doc.items():
        if key in ('x_over_l', 'mesh_fingerprint'):
            continue
        rings = index_in(key[4:]) if isinstance(key, str) and key.startswith('ring') \
            else None
        if rings not in kh:
            raise ConfigError(f"{path}: key '{w}{key}' must be ring<K> for a ring count "
                              f'the table holds ({sorted(kh)})')
        if not isinstance(nodes, dict):
            raise ConfigError(f"{path}: key '{w}{key}' must be a mapping node_<i>: [...]")
        per = {}
        for name in nodes:
            node = index_in(name[5:]) if isinstance(name, str) and name.startswith('node_') \
                else None
            if node is None:
                raise ConfigError(f"{path}: key '{w}{key}.{name}' must be node_<index> "
                                  '(at most nine digits)')
            arr = get_key(path, nodes, name, list, where=f'{w}{key}.')
            if len(arr) != len(grid) or not (arr > 0).all():
                raise ConfigError(f"{path}: key '{w}{key}.{name}' must hold {len(grid)} "
                                  'positive factors (one per node_corrections.x_over_l)')
            per[node] = arr
        out[rings] = per
    return grid, out, fingerprint
