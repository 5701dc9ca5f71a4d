"""Writing tissue parameter files: a tissue and its tables as the ROS 2 --params-file YAML
that `config.load_tissue` reads back."""
import yaml

from hapticsub_ros.core.files.atomic_files import write_text
from hapticsub_ros.core.files.config import GRASP_MAX_FORCE_N, load_tissue


def law_keys(tissue):
    """The optional keys of a tissue's stiffening and relaxation (core/laws.py): only those
    that differ from a linear, elastic tissue, so that such a file is written as before."""
    law, out = tissue.law, {}
    if law.home_b:
        out['home_stiffening'] = float(law.home_b)
    if law.mesh_b:
        out['mesh_stiffening'] = float(law.mesh_b)
    if law.relaxes:
        out['relaxed_home_stiffness'] = tissue.relaxed_stiffness()
        out['relaxation_time_s'] = float(law.relax_tau)
    return out


def tissue_document(tissue, luts):
    """The parameter-file mapping of a tissue with its tables (`luts`: scene -> table)."""
    t = {'name': tissue.name}
    if tissue.description:
        t['description'] = tissue.description
    if tissue.source:
        t['source'] = tissue.source
    t.update(home_stiffness=tissue.home_stiffness, mesh_stiffness=tissue.mesh_stiffness,
             node_mass=tissue.node_mass, damping=tissue.damping)
    if tissue.grasp_max_force_n != GRASP_MAX_FORCE_N:
        t['grasp_max_force_n'] = tissue.grasp_max_force_n
    t.update(law_keys(tissue))
    return {'/**': {'ros__parameters': {'tissue': t, 'lut': luts}}}


HEADER = """# hapticsub_ros tissue parameter file (ROS 2 --params-file format), SI units:
#   home_stiffness Kh [N/m], mesh_stiffness Km [N/m], node_mass m [kg], damping D [N s/m];
#   optional home_stiffening b_h [1/m], mesh_stiffening b_m [-], relaxed_home_stiffness
#   [N/m], relaxation_time_s [s] (stiffening and relaxation, core/laws.py).
# lut.<scene>: calibrated K'h/Kh and K'm/Km of the subdivided area against x/L
# (x: contact depth [m], L: the scene's coarse element size [m]), written by
# `hapticsub calibrate` / `ros2 run hapticsub_ros calibration`; see docs/calibration.md.
"""


class _Dumper(getattr(yaml, 'CSafeDumper', yaml.SafeDumper)):
    """Block-style mappings, flow-style lists: tables stay readable (libyaml's emitter where
    PyYAML has it: a tissue file of three scenes' tables in a tenth of the time)."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence(
    'tag:yaml.org,2002:seq', v, flow_style=True))
_Dumper.add_representer(dict, lambda d, v: d.represent_mapping(
    'tag:yaml.org,2002:map', v.items(), flow_style=False))


def write_tissue(path, tissue, luts):
    """Write a tissue parameter file atomically (`atomic_files.write_text`: a crash, a full
    disk or a planted link never leaves half a file); it must load as a tissue before it
    replaces the old file. A read-modify-write holds `atomic_files.locked(path)`."""
    text = HEADER + yaml.dump(tissue_document(tissue, luts), Dumper=_Dumper, sort_keys=False,
                              width=96)
    return write_text(path, text, check=load_tissue)


def _rings_doc(kh, km, by_valence=None):
    """The ringK_kh_scale / ringK_km_scale keys (and `by_valence`) of one table."""
    out = {}
    for k in sorted(kh):
        out[f'ring{k}_kh_scale'] = [float(v) for v in kh[k]]
        out[f'ring{k}_km_scale'] = [float(v) for v in km[k]]
    if by_valence:
        out['by_valence'] = {f'valence_{v}': _rings_doc(*by_valence[v])
                             for v in sorted(by_valence)}
    return out


def ball_document(table):
    """A LutTable's ball tables (`by_radius`) back to their `ball` mapping; None without."""
    if not table.by_radius:
        return None
    radii = sorted(table.by_radius)
    doc = {'radius_over_l': [float(r) for r in radii]}
    for i, r in enumerate(radii, 1):
        doc[f'radius_{i}'] = _rings_doc(*table.by_radius[r])
    if table.ball_inputs:
        doc['inputs'] = dict(table.ball_inputs)
    if table.ball_provenance:
        doc['provenance'] = dict(table.ball_provenance)
    return doc


def lut_to_document(table):
    """A LutTable back to its file mapping."""
    doc = {'x_over_l': [float(x) for x in table.x_over_l]}
    doc.update(_rings_doc(table.kh_scale, table.km_scale, table.by_valence))
    if table.by_node:
        doc['node_corrections'] = {'mesh_fingerprint': table.node_mesh,
                                   'x_over_l': [float(x) for x in table.node_x_over_l]}
        for k, per in sorted(table.by_node.items()):
            doc['node_corrections'][f'ring{k}'] = {
                f'node_{n}': [round(float(x), 9) for x in per[n]] for n in sorted(per)}
    if table.inputs:
        doc['inputs'] = dict(table.inputs)
    if table.provenance:
        doc['provenance'] = table.provenance
    ball = ball_document(table)
    if ball is not None:
        doc['ball'] = ball
    return doc
