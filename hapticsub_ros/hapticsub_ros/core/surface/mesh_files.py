"""Mesh files: OBJ and PLY (ASCII and binary) read into vertices and faces, checked.

Polygons are fanned into triangles; `mesh.validate` checks what was read and names the file
and the first offending element. Every read error is one line, a `MeshError` naming the file
(and the line or element); every count a file declares is checked against core/limits.py
before anything of that size is allocated, and every face index against the vertices there
are (never wrapped: an OBJ index counts from 1, or back from -1).
"""
import os
import re

import numpy as np

from hapticsub_ros.core.errors import shown
from hapticsub_ros.core.limits import MAX_MESH_FILE_BYTES, MAX_NODES, MAX_TRIANGLES, \
    check_file
from hapticsub_ros.core.surface.mesh import MeshError, validate


def load_mesh(path, *, scale=1.0):
    """Read an OBJ or PLY (ASCII or binary little/big endian) triangle mesh.

    Polygons with more than three corners are fanned into triangles. Coordinates are
    multiplied by `scale` (for example 0.001 for a file in millimetres). The result is
    validated with `validate`, which names the file and the offending element.
    """
    ext = os.path.splitext(path)[1].lower()
    check_file(path, MAX_MESH_FILE_BYTES, 'mesh', MeshError)
    if ext not in ('.obj', '.ply'):
        raise MeshError(f'{path}: unknown mesh format {shown(ext)} (OBJ and PLY are read)')
    try:
        v, f = _read_obj(path) if ext == '.obj' else _read_ply(path)
    except OSError as exc:
        raise MeshError(f'{path}: cannot be read ({exc.strerror or exc})') from None
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3) * scale
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    validate(v, f, source=path)
    return v, f.astype(np.int32)


def _fan(poly):
    return [(poly[0], poly[k], poly[k + 1]) for k in range(1, len(poly) - 1)]


def _too_many(where, what, limit):
    return MeshError(f'{where}: more than {limit} {what} (the most a mesh may have, '
                     'core/limits.py)')


def _obj_index(where, token, n_before):
    """The 0-based vertex of an OBJ face corner `token` (`i`, `i/t`, `i/t/n`): i in 1..N
    counts from the first vertex, -1..-n_before back from the last one read so far."""
    text = token.split('/')[0]
    if not re.fullmatch(r'-?[0-9]{1,12}', text):
        raise MeshError(f'{where}: face index {shown(text)} is not an integer of at most '
                        '12 digits')
    i = int(text)
    if 1 <= i <= MAX_NODES:
        return i - 1
    if -n_before <= i <= -1:
        return n_before + i
    back = f'-{n_before}..-1 (counted back from the {n_before} vertices before it)' \
        if n_before else 'no negative index (no vertex before it to count back from)'
    raise MeshError(f'{where}: face index {i} indexes a vertex outside 1..{MAX_NODES} and '
                    f'{back}')


def _read_obj(path):
    verts, faces, first_use = [], [], {}
    with open(path, encoding='utf-8', errors='replace') as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            where = f'{path}:{lineno}'
            if not parts:
                continue
            if parts[0] == 'v':
                if len(verts) == MAX_NODES:
                    raise _too_many(where, 'vertices', MAX_NODES)
                try:
                    verts.append([float(x) for x in parts[1:4]])
                except ValueError:
                    raise MeshError(f'{where}: a vertex coordinate is not a number: '
                                    f'{shown(line.strip())}') from None
                if len(verts[-1]) != 3:
                    raise MeshError(f'{where}: a vertex needs three coordinates: '
                                    f'{shown(line.strip())}')
            elif parts[0] == 'f':
                idx = [_obj_index(where, p, len(verts)) for p in parts[1:]]
                if len(idx) < 3:
                    raise MeshError(f'{where}: a face needs three corners: '
                                    f'{shown(line.strip())}')
                if len(faces) + len(idx) - 2 > MAX_TRIANGLES:
                    raise _too_many(where, 'triangles', MAX_TRIANGLES)
                first_use.setdefault(max(idx), lineno)
                faces += _fan(idx)
    beyond = [i for i in first_use if i >= len(verts)]
    if beyond:
        i = min(beyond, key=first_use.get)
        raise MeshError(f'{path}:{first_use[i]}: face index {i + 1} indexes a vertex outside '
                        f'1..{len(verts)} (the file has {len(verts)} vertices)')
    return verts, faces


_PLY_TYPES = {'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1', 'short': 'i2',
              'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2', 'int': 'i4', 'int32': 'i4',
              'uint': 'u4', 'uint32': 'u4', 'float': 'f4', 'float32': 'f4', 'double': 'f8',
              'float64': 'f8'}
_PLY_FORMATS = ('ascii', 'binary_little_endian', 'binary_big_endian')
# The most rows an element may declare: vertices and faces as a mesh may have; any other
# element (edges, materials) is read past, and as many as faces allowed.
_PLY_ROWS = {'vertex': MAX_NODES, 'face': MAX_TRIANGLES}


def _ply_property(where, words):
    """(name, type) or (name, (count type, item type)) of a `property` line's words."""
    if words[1:2] == ['list']:
        if len(words) != 5:
            raise MeshError(f'{where}: a list property is "property list <count type> '
                            '<item type> <name>"')
        types = words[2:4]
    elif len(words) != 3:
        raise MeshError(f'{where}: a property is "property <type> <name>"')
    else:
        types = words[1:2]
    for t in types:
        if t not in _PLY_TYPES:
            raise MeshError(f'{where}: unknown PLY property type {shown(t)} (known: '
                            f"{', '.join(_PLY_TYPES)})")
    if len(types) == 2 and _PLY_TYPES[types[0]][0] == 'f':
        raise MeshError(f'{where}: a list count type must be an integer type, got {types[0]}')
    return words[-1], types[0] if len(types) == 1 else tuple(types)


def _ply_element(where, words):
    """[name, count, properties] of an `element` line's words, its count within limits."""
    if len(words) != 3 or not (words[2].isascii() and words[2].isdigit()):
        raise MeshError(f'{where}: an element is "element <name> <count>"')
    count, limit = int(words[2][:20]), _PLY_ROWS.get(words[1], MAX_TRIANGLES)
    if len(words[2]) > 20 or count > limit:
        raise MeshError(f'{where}: element {shown(words[1])} declares {words[2][:24]} rows, '
                        f'more than the {limit} a mesh may have (core/limits.py)')
    return [words[1], count, []]


def _ply_header(path, fh):
    """(format, [[name, count, [(property name, type), ...]], ...]) of a PLY header."""
    if fh.readline().strip() != b'ply':
        raise MeshError(f'{path}: not a PLY file (no "ply" magic line)')
    fmt, elements = None, []
    for lineno in range(2, 100_000):
        line = fh.readline()
        where = f'{path}:{lineno}'
        if not line:
            raise MeshError(f'{path}: PLY header has no end_header')
        words = line.decode('ascii', 'replace').split()
        if not words or words[0] in ('comment', 'obj_info'):
            continue
        if words[0] == 'end_header':
            break
        if words[0] == 'format':
            if len(words) != 3 or words[1] not in _PLY_FORMATS:
                raise MeshError(f'{where}: unsupported PLY format {shown(line.strip())} '
                                f"({', '.join(_PLY_FORMATS)})")
            fmt = words[1]
        elif words[0] == 'element':
            elements.append(_ply_element(where, words))
            if [e[0] for e in elements].count(elements[-1][0]) > 1:
                raise MeshError(f'{where}: element {shown(words[1])} is declared twice')
        elif words[0] == 'property':
            if not elements:
                raise MeshError(f'{where}: a property before any element')
            prop = _ply_property(where, words)
            if prop[0] in [p for p, _ in elements[-1][2]]:
                raise MeshError(f'{where}: property {shown(prop[0])} is declared twice')
            elements[-1][2].append(prop)
        else:
            raise MeshError(f'{where}: unknown PLY header line {shown(line.strip())}')
    else:
        raise MeshError(f'{path}: PLY header has no end_header in its first 100000 lines')
    if fmt is None:
        raise MeshError(f'{path}: PLY header has no format line')
    return fmt, elements


class _Body:
    """The rows of a PLY body, ASCII or binary; each read names the file, element and row
    when the body ends early or holds something else than its header says."""

    def __init__(self, path, fmt, data):
        self.path, self.ascii, self.pos = path, fmt == 'ascii', 0
        self.endian = '>' if fmt == 'binary_big_endian' else '<'
        self.data = data.split() if self.ascii else data
        self.where = ''

    def _ascii(self, kind, k):
        if self.pos + k > len(self.data):
            raise MeshError(f'{self.path}: the PLY body ends in {self.where} (its header '
                            'declares more)')
        tokens = self.data[self.pos:self.pos + k]
        self.pos += k
        try:
            if kind[0] == 'f':
                return [float(t) for t in tokens]
            return [int(t) for t in tokens]
        except ValueError:
            raise MeshError(f'{self.path}: {self.where} holds {shown(b" ".join(tokens))}, '
                            f'not {k} values of type {kind}') from None

    def values(self, kind, k=1):
        """k values of PLY dtype code `kind` ('f4', 'u1', ...), as Python numbers."""
        if self.ascii:
            return self._ascii(kind, k)
        dt = np.dtype(self.endian + kind)
        if self.pos + dt.itemsize * k > len(self.data):
            raise MeshError(f'{self.path}: the PLY body ends in {self.where} (its header '
                            'declares more)')
        out = np.frombuffer(self.data, dt, k, self.pos).tolist()
        self.pos += dt.itemsize * k
        return out

    def table(self, props, count):
        """A binary element of scalar properties only: a structured array of `count` rows."""
        dt = np.dtype([(f'p{i}', self.endian + _PLY_TYPES[t]) for i, (_, t) in
                       enumerate(props)])
        if self.pos + dt.itemsize * count > len(self.data):
            raise MeshError(f'{self.path}: the PLY body holds {len(self.data) - self.pos} '
                            f'bytes for {self.where}, its header declares {count} rows of '
                            f'{dt.itemsize} bytes')
        out = np.frombuffer(self.data, dt, count, self.pos)
        self.pos += dt.itemsize * count
        return out


def _ply_rows(body, name, count, props):
    """The element's rows: a structured array (binary, scalar properties), else a list of
    rows of values (a list property's value a list)."""
    body.where = f'element {shown(name)}'
    if not body.ascii and all(isinstance(t, str) for _, t in props):
        return body.table(props, count)
    rows = []
    for row in range(count):
        body.where = f'element {shown(name)} row {row}'
        values = []
        for _, t in props:
            if isinstance(t, str):
                values += body.values(_PLY_TYPES[t])
                continue
            k = body.values(_PLY_TYPES[t[0]])[0]
            if not 0 <= k <= 1000:
                raise MeshError(f'{body.path}: {body.where}: a list of {k} items (0..1000 '
                                'are read)')
            values.append(body.values(_PLY_TYPES[t[1]], k))
        rows.append(values)
    return rows


def _read_ply(path):
    with open(path, 'rb') as fh:
        fmt, elements = _ply_header(path, fh)
        data = fh.read()
    n_verts = next((count for name, count, _ in elements if name == 'vertex'), None)
    if n_verts is None:
        raise MeshError(f'{path}: PLY file has no vertex element')
    body, verts, faces = _Body(path, fmt, data), None, []
    for name, count, props in elements:
        rows = _ply_rows(body, name, count, props)
        names = [p for p, _ in props]
        if name == 'vertex':
            if not {'x', 'y', 'z'} <= {p for p, t in props if isinstance(t, str)}:
                raise MeshError(f'{path}: PLY vertex element lacks x, y or z (scalar '
                                'properties)')
            ix = [names.index(c) for c in 'xyz']
            verts = np.column_stack([rows[f'p{i}'] for i in ix]) \
                if isinstance(rows, np.ndarray) else [[r[i] for i in ix] for r in rows]
        elif name == 'face':
            faces = _ply_faces(path, props, rows, n_verts)
    return verts, faces


def _ply_faces(path, props, rows, n_verts):
    """The fanned triangles of the face element's rows, every index in 0..n_verts - 1."""
    names = [p for p, _ in props]
    key = 'vertex_indices' if 'vertex_indices' in names else 'vertex_index'
    if key not in names or isinstance(props[names.index(key)][1], str):
        raise MeshError(f'{path}: PLY face element lacks a list property vertex_indices')
    k, faces = names.index(key), []
    for row, r in enumerate(rows):
        corners = r[k]
        bad = [i for i in corners if not (0 <= i < n_verts and float(i).is_integer())]
        if bad or len(corners) < 3:
            raise MeshError(f'{path}: PLY face {row} {shown(corners)} ' + (
                f'indexes a vertex outside 0..{n_verts - 1}' if bad else
                'has fewer than three corners'))
        if len(faces) + len(corners) - 2 > MAX_TRIANGLES:
            raise _too_many(f'{path}: PLY face {row}', 'triangles', MAX_TRIANGLES)
        faces += _fan([int(i) for i in corners])
    return faces
