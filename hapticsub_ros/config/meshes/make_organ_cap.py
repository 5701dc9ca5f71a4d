"""Writes organ_cap.obj: the top of an ellipsoid (semi-axes 120, 80, 50 mm), an organ-like
curved surface of varying curvature, top at the origin, outward normal +z there.

    .venv/bin/python config/meshes/make_organ_cap.py
"""
import os

import numpy as np

from hapticsub_ros.core.surface.mesh import icosphere


def main():
    v, f = icosphere(3, 1.0)
    v = v * np.array([0.12, 0.08, 0.05])
    keep = v[f].mean(axis=1)[:, 2] > 0.012
    f = f[keep]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    v, f = v[used] - np.array([0.0, 0.0, 0.05]), remap[f]
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'organ_cap.obj')
    with open(path, 'w') as fh:
        fh.write('# organ_cap: ellipsoid cap, metres; made by make_organ_cap.py\n')
        fh.writelines(f'v {x:.9f} {y:.9f} {z:.9f}\n' for x, y, z in v)
        fh.writelines(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in f)
    print(f'{path}: {len(v)} vertices, {len(f)} triangles')


if __name__ == '__main__':
    main()
