"""The ball tool's tables (`lut.<scene>.ball`): one fixed-ratio table per calibrated radius,
the target the coarse mesh pressed by the same ball to the same depth (core/statics/ball_statics.py,
`Calibrator(tool_radius=R)`), for the contact node and each valence class's node as the
point's table is.

File layout (docs/calibration.md):

    ball:
      radius_over_l: [0.333333333333, 0.666666666667, 1.0, 1.5]   # R / L, increasing
      radius_1: {ring1_kh_scale: [...], ring1_km_scale: [...], ..., by_valence: {...}}
      ...
      inputs: {point_fingerprint: ..., radius_over_l: [...], fingerprint: ...}
      provenance: {...}

R / L = 0 is the point's own table. A radius between two calibrated ones is refused at start
with the command that calibrates it, not interpolated (`core.lut.LookupTable.for_ball`).
"""
import hashlib
import json

from hapticsub_ros.calibration.work import Task
from hapticsub_ros.core.files.config import ConfigError
from hapticsub_ros.core.statics.lut_calibration import NoSolution, lut_entry

#: The radii `hapticsub calibrate --tool-radius` is given for the shipped tables [R / L].
SHIPPED_RATIOS = (0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.5)


def ratio_of(text, element_size, what='--tool-radius'):
    """R / L of one radius: metres ('0.01'), or a multiple of the scene's element size L
    ('0.5L', 'L/3', '2L/3'). ConfigError naming `what` and the value when it is not a finite
    radius >= 0."""
    raw = str(text).strip()
    try:
        if 'L' in raw:
            num, _, den = raw.partition('/')
            head = num.replace('L', '').strip()
            ratio = (float(head) if head else 1.0) / (float(den) if den else 1.0)
        else:
            ratio = float(raw) / element_size
    except ValueError:
        raise ConfigError(f"{what}: {raw!r} is not a radius (metres, or a multiple of the "
                          "scene's element size such as 0.5L or L/3)") from None
    if not 0.0 <= ratio < float('inf'):
        raise ConfigError(f'{what}: {raw!r} must be a finite radius >= 0')
    return ratio


def parse_radii(values, element_size):
    """R / L of each `--tool-radius` value (`ratio_of`), sorted, unique, 0 dropped (the
    point's own table)."""
    return sorted({round(r, 12) for r in (ratio_of(v, element_size) for v in values) if r})


def ball_inputs(point_inputs, ratios):
    """What the ball tables depend on: the point table's inputs (its fingerprint) and the
    radii, with a hash of both."""
    items = {'point_fingerprint': point_inputs['fingerprint'],
             'radius_over_l': [float(r) for r in ratios]}
    digest = hashlib.sha256(json.dumps(items, sort_keys=True).encode()).hexdigest()[:16]
    return dict(items, fingerprint=digest)


def ball_tasks(contact, classes_at, grid, rings, q, ratios, element_size):
    """The tasks of the ball tables: per radius the contact node's and each class node's."""
    per_table = len(grid) * (1 + len(rings))
    nodes = [(contact, 'contact node')] + [(n, f'valence {v} node')
                                           for v, n in sorted(classes_at.items())]
    return [Task('table', node, (grid, tuple(rings), q, r * element_size), per_table,
                 f'ball R/L {r:.3g}, {label}') for r in ratios for node, label in nodes]


def kept_tables(current, point_inputs, ratios):
    """{R / L: its `radius_<i>` mapping} of the requested radii that `current` (the file's
    LutTable, or None) already holds for the same point inputs: not recomputed, so that one
    radius more costs one radius."""
    from hapticsub_ros.core.files.tissue_files import ball_document
    if current is None or current.ball_inputs.get('point_fingerprint') != \
            point_inputs['fingerprint']:
        return {}
    doc = ball_document(current) or {}
    held = doc.get('radius_over_l', [])
    out = {}
    for ratio in ratios:
        for i, r in enumerate(held, 1):
            if abs(r - ratio) <= 1e-9 * max(1.0, ratio):
                out[ratio] = doc[f'radius_{i}']
    return out


def ball_section(results, kept, classes_at, rings, q, ratios, inputs, where, provenance):
    """The `ball` mapping of `ratios`: the `kept` radii's tables as they are, the others'
    from the tasks' results (`ball_tasks` of the radii not kept, in their order)."""
    section = {'radius_over_l': [float(r) for r in ratios]}
    per = 1 + len(classes_at)
    fresh = iter(range(0, len(results), per))
    for i, ratio in enumerate(ratios):
        if ratio in kept:
            section[f'radius_{i + 1}'] = kept[ratio]
            continue
        j = next(fresh)
        main, others = results[j], results[j + 1:j + per]
        try:
            entry = {k: v for k, v in lut_entry(main, rings, q).items()
                     if k.startswith('ring')}
            classes = {f'valence_{v}': {k: e for k, e in lut_entry(o, rings, q).items()
                                        if k.startswith('ring')}
                       for (v, _), o in zip(sorted(classes_at.items()), others)}
        except NoSolution as exc:
            raise ConfigError(f'{where}: ball R/L = {ratio:g}: {exc}') from None
        if classes:
            entry['by_valence'] = classes
        section[f'radius_{i + 1}'] = entry
    section['inputs'] = inputs
    prov = dict(results[0].provenance) if results else dict(provenance)
    prov.pop('tool_radius', None)
    section['provenance'] = dict(prov, method='fixed_ratio', ratio_km_over_kh=float(q),
                                 target='the coarse mesh pressed by the same ball to the '
                                        'same depth (core/statics/ball_statics.py)',
                                 valence_nodes={int(v): int(n) for v, n in classes_at.items()})
    return section
