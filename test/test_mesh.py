"""Mesh builders, loaders and validation."""
import numpy as np
import pytest

from hapticsub_ros.core.surface.mesh import MeshError, edges_of, flat_patch, hemisphere, icosphere, \
    make_mesh, validate
from hapticsub_ros.core.surface.mesh_files import load_mesh


@pytest.mark.parametrize('rings', [1, 3, 6])
def test_flat_patch_is_a_regular_hexagon_of_equilateral_triangles(rings):
    v, f = flat_patch(rings, 0.03)
    assert len(v) == 1 + 3 * rings * (rings + 1)
    assert len(f) == 6 * rings * rings
    e = edges_of(f)
    lengths = np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)
    np.testing.assert_allclose(lengths, 0.03, rtol=1e-12)
    assert np.all(v[:, 2] == 0.0) and np.all(v[0] == 0.0)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(normals[:, 2] > 0), 'triangles must be counter-clockwise seen from +z'


def test_icosphere_is_closed_and_on_the_sphere():
    v, f = icosphere(2, 0.5)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.5, rtol=1e-12)
    e = edges_of(f)
    assert len(v) - len(e) + len(f) == 2  # Euler characteristic of a sphere
    centroids = v[f].mean(axis=1)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(np.einsum('ij,ij->i', normals, centroids) > 0), 'outward orientation'


def test_hemisphere_pole_at_origin_centre_below():
    v, f = hemisphere(3, 0.1)
    np.testing.assert_allclose(v[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(v - [0, 0, -0.1], axis=1), 0.1, rtol=1e-12)
    assert v[:, 2].min() > -0.1 - 1e-12
    validate(v, f, source='hemisphere')
    e = edges_of(f)
    assert len(v) - len(e) + len(f) == 1  # a disc


def _write_obj(path, v, f):
    with open(path, 'w') as fh:
        fh.writelines(f'v {x} {y} {z}\n' for x, y, z in v)
        fh.writelines(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in f)


def _write_ply(path, v, f, binary):
    header = ['ply', f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
              f'element vertex {len(v)}', 'property float x', 'property float y',
              'property float z', f'element face {len(f)}',
              'property list uchar int vertex_indices', 'end_header']
    with open(path, 'wb') as fh:
        fh.write(('\n'.join(header) + '\n').encode())
        if binary:
            fh.write(np.asarray(v, dtype='<f4').tobytes())
            for tri in f:
                fh.write(np.uint8(3).tobytes() + np.asarray(tri, dtype='<i4').tobytes())
        else:
            fh.write(''.join(f'{x} {y} {z}\n' for x, y, z in v).encode())
            fh.write(''.join(f'3 {a} {b} {c}\n' for a, b, c in f).encode())


@pytest.mark.parametrize('fmt', ['obj', 'ply-ascii', 'ply-binary'])
def test_mesh_files_round_trip(tmp_path, fmt):
    v, f = hemisphere(2, 0.1)
    path = tmp_path / ('m.obj' if fmt == 'obj' else 'm.ply')
    if fmt == 'obj':
        _write_obj(path, v, f)
    else:
        _write_ply(path, v, f, binary=fmt == 'ply-binary')
    v2, f2 = load_mesh(str(path))
    np.testing.assert_allclose(v2, v, atol=1e-7)
    np.testing.assert_array_equal(f2, f)


def test_obj_quads_are_fanned_and_scaled(tmp_path):
    path = tmp_path / 'quad.obj'
    path.write_text('v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n')
    v, f = load_mesh(str(path), scale=0.001)
    assert f.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert v.max() == pytest.approx(0.001)


BAD = {
    'nan': ('v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n', 'vertex 1 has a non-finite'),
    'degenerate': ('v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n', 'triangle 0 [0, 1, 2] is degenerate'),
    'repeated': ('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2\n', 'triangle 0 [0, 1, 1] is degenerate'),
    'duplicate': ('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 2 3 1\n', 'triangle 1 duplicates'),
    'non-manifold': ('v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\n'
                     'f 1 2 3\nf 2 1 4\nf 1 2 5\n', 'shared by 3 triangles'),
    'range': ('v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n', 'indexes a vertex outside'),
}


@pytest.mark.parametrize('case', sorted(BAD))
def test_invalid_mesh_file_names_file_and_element(tmp_path, case):
    text, expected = BAD[case]
    path = tmp_path / f'{case}.obj'
    path.write_text(text)
    with pytest.raises(MeshError) as err:
        load_mesh(str(path))
    assert str(path) in str(err.value)
    assert expected in str(err.value)


def test_make_mesh_rest_lengths_and_constants():
    v, f = flat_patch(2, 0.02)
    m = make_mesh(v, f, kh=10.0, km=20.0, mass=1e-3, damping=0.1)
    np.testing.assert_allclose(m.edge_rest_length, 0.02)
    assert m.node_kh.tolist() == [10.0] * m.n_nodes
    assert np.all(m.edge_km == 20.0) and np.all(m.node_level == 0)
    assert m.element_size() == pytest.approx(0.02)


def test_fingerprint_follows_the_rest_mesh_not_its_state():
    from meshes import patch
    a = patch(3)
    b = a.copy()
    b.node_pos += 1e-3  # a deformed state: same mesh
    assert a.fingerprint() == b.fingerprint() == patch(3).fingerprint()
    c = a.copy()
    c.node_rest[5, 2] += 1e-3 * a.element_size()
    assert c.fingerprint() != a.fingerprint()
    assert patch(4).fingerprint() != a.fingerprint()
