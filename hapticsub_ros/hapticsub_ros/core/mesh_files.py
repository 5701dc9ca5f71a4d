"""Mesh files: OBJ and PLY (ASCII and binary) read into vertices and faces, checked.

Polygons are fanned into triangles; `mesh.validate` checks what was read and names the file
and the first offending element.
"""
import os

import numpy as np

from hapticsub_ros.core.mesh import MeshError, validate


def load_mesh(path, *, scale=1.0):
    """Read an OBJ or PLY (ASCII or binary little/big endian) triangle mesh.

    Polygons with more than three corners are fanned into triangles. Coordinates are
    multiplied by `scale` (for example 0.001 for a file in millimetres). The result is
    validated with `validate`, which names the file and the offending element.
    """
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise MeshError(f'{path}: no such mesh file')
    if ext == '.obj':
        v, f = _read_obj(path)
    elif ext == '.ply':
        v, f = _read_ply(path)
    else:
        raise MeshError(f'{path}: unknown mesh format {ext!r} (OBJ and PLY are read)')
    v = np.asarray(v, dtype=np.float64) * scale
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    validate(v, f, source=path)
    return v, f.astype(np.int32)


def _fan(poly):
    return [(poly[0], poly[k], poly[k + 1]) for k in range(1, len(poly) - 1)]


def _read_obj(path):
    verts, faces = [], []
    with open(path, encoding='utf-8', errors='replace') as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                if parts[0] == 'v':
                    verts.append([float(x) for x in parts[1:4]])
                    if len(verts[-1]) != 3:
                        raise ValueError('a vertex needs three coordinates')
                elif parts[0] == 'f':
                    idx = [int(p.split('/')[0]) for p in parts[1:]]
                    idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                    if len(idx) < 3:
                        raise ValueError('a face needs three corners')
                    faces += _fan(idx)
            except ValueError as exc:
                raise MeshError(f'{path}:{lineno}: {exc}: {line.strip()!r}') from None
    return np.array(verts).reshape(-1, 3), np.array(faces).reshape(-1, 3)


_PLY_TYPES = {'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1', 'short': 'i2',
              'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2', 'int': 'i4', 'int32': 'i4',
              'uint': 'u4', 'uint32': 'u4', 'float': 'f4', 'float32': 'f4', 'double': 'f8',
              'float64': 'f8'}


def _read_ply(path):
    with open(path, 'rb') as fh:
        if fh.readline().strip() != b'ply':
            raise MeshError(f'{path}: not a PLY file (no "ply" magic line)')
        fmt, elements = None, []
        while True:
            line = fh.readline()
            if not line:
                raise MeshError(f'{path}: PLY header has no end_header')
            words = line.decode('ascii', 'replace').split()
            if not words or words[0] in ('comment', 'obj_info'):
                continue
            if words[0] == 'format':
                fmt = words[1]
            elif words[0] == 'element':
                elements.append((words[1], int(words[2]), []))
            elif words[0] == 'property':
                elements[-1][2].append(words[1:])
            elif words[0] == 'end_header':
                break
        body = fh.read()
    if fmt not in ('ascii', 'binary_little_endian', 'binary_big_endian'):
        raise MeshError(f'{path}: unsupported PLY format {fmt!r}')
    verts, faces = None, []
    if fmt == 'ascii':
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = []
                for prop in props:
                    if prop[0] == 'list':
                        k = int(tokens[pos]); pos += 1  # noqa: E702
                        row.append([float(t) for t in tokens[pos:pos + k]]); pos += k  # noqa
                    else:
                        row.append(float(tokens[pos])); pos += 1  # noqa: E702
                rows.append(row)
            verts, faces = _ply_collect(path, name, props, rows, verts, faces)
    else:
        endian = '<' if fmt == 'binary_little_endian' else '>'
        pos = 0
        for name, count, props in elements:
            rows = []
            if all(p[0] != 'list' for p in props):
                dt = np.dtype([(p[1], endian + _PLY_TYPES[p[0]]) for p in props])
                arr = np.frombuffer(body, dtype=dt, count=count, offset=pos)
                pos += dt.itemsize * count
                rows = [[float(r[p[1]]) for p in props] for r in arr] if name != 'vertex' \
                    else arr
            else:
                for _ in range(count):
                    row = []
                    for prop in props:
                        if prop[0] == 'list':
                            ct, it = np.dtype(endian + _PLY_TYPES[prop[1]]), \
                                np.dtype(endian + _PLY_TYPES[prop[2]])
                            k = int(np.frombuffer(body, ct, 1, pos)[0]); pos += ct.itemsize  # noqa
                            row.append(np.frombuffer(body, it, k, pos).tolist())
                            pos += it.itemsize * k
                        else:
                            t = np.dtype(endian + _PLY_TYPES[prop[0]])
                            row.append(float(np.frombuffer(body, t, 1, pos)[0])); pos += t.itemsize  # noqa
                    rows.append(row)
            verts, faces = _ply_collect(path, name, props, rows, verts, faces)
    if verts is None:
        raise MeshError(f'{path}: PLY file has no vertex element')
    return verts, np.array(faces).reshape(-1, 3)


def _ply_collect(path, name, props, rows, verts, faces):
    names = [p[-1] for p in props]
    if name == 'vertex':
        if not {'x', 'y', 'z'} <= set(names):
            raise MeshError(f'{path}: PLY vertex element lacks x, y or z')
        if isinstance(rows, np.ndarray):
            verts = np.column_stack([rows['x'], rows['y'], rows['z']]).astype(np.float64)
        else:
            ix = [names.index(c) for c in 'xyz']
            verts = np.array([[r[i] for i in ix] for r in rows], dtype=np.float64)
    elif name == 'face':
        key = 'vertex_indices' if 'vertex_indices' in names else 'vertex_index'
        if key not in names:
            raise MeshError(f'{path}: PLY face element lacks vertex_indices')
        k = names.index(key)
        for r in rows:
            faces += _fan([int(i) for i in r[k]])
    return verts, faces
