"""Contact geometry: the node nearest the tip, the closest point on a triangle, casts along
a normal line, and the surface point under the tip. numba, scalar arithmetic (no temporary
arrays in the haptic loop)."""
from typing import NamedTuple

import numba as nb
import numpy as np

from hapticsub_ros.core.springs import JIT


@nb.njit(**JIT)
def nearest_rest_node(rest, tip, current):
    """(nearest node, its distance, distance of node `current`) from `tip` to rest nodes."""
    best, best_d2, cur_d2 = -1, np.inf, np.inf
    for i in range(rest.shape[0]):
        d2 = (rest[i, 0] - tip[0]) ** 2 + (rest[i, 1] - tip[1]) ** 2 + (rest[i, 2] - tip[2]) ** 2
        if d2 < best_d2:
            best, best_d2 = i, d2
        if i == current:
            cur_d2 = d2
    return best, np.sqrt(best_d2), np.sqrt(cur_d2)


@nb.njit(inline='always', **JIT)
def _sub_dot(pts, i, j, k, q):
    """(x_i - x_j) . (x_k - q) for rows i, j, k of pts and a point q (3,)."""
    return (pts[i, 0] - pts[j, 0]) * (pts[k, 0] - q[0]) + \
        (pts[i, 1] - pts[j, 1]) * (pts[k, 1] - q[1]) + \
        (pts[i, 2] - pts[j, 2]) * (pts[k, 2] - q[2])


@nb.njit(**JIT)
def closest_on_triangle(pts, a, b, c, p):
    """Barycentric weights (u, v, w) of the point of triangle (pts[a], pts[b], pts[c])
    closest to p (Ericson, Real-Time Collision Detection, 5.1.5): exact zeros outside the
    nearest feature. Scalar arithmetic only (no temporary arrays in the haptic loop)."""
    # ab . ap = (b - a) . (p - a) = -((b - a) . (a - p)), and so on.
    d1, d2 = -_sub_dot(pts, b, a, a, p), -_sub_dot(pts, c, a, a, p)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3, d4 = -_sub_dot(pts, b, a, b, p), -_sub_dot(pts, c, a, b, p)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5, d6 = -_sub_dot(pts, b, a, c, p), -_sub_dot(pts, c, a, c, p)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return 1.0 - v - w, v, w


@nb.njit(**JIT)
def contact_point(rest, tris, candidates, tip, weights):
    """The point of the rest surface closest to `tip` over the triangles `candidates`:
    returns its triangle (an index into tris) and writes its barycentric weights (3,)."""
    best, best_d2 = -1, np.inf
    for t in candidates:
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        u, v, w = closest_on_triangle(rest, a, b, c, tip)
        d2 = 0.0
        for d in range(3):
            e = u * rest[a, d] + v * rest[b, d] + w * rest[c, d] - tip[d]
            d2 += e * e
        if d2 < best_d2:
            best, best_d2 = t, d2
            weights[0], weights[1], weights[2] = u, v, w
    return best


@nb.njit(**JIT)
def cast_onto(pts, tris, candidates, o, n, weights):
    """The triangle of `candidates` that the line o + s n crosses nearest to o (smallest
    |s|), writing the crossing's barycentric weights (3,) (clamped at 0, renormalised);
    -1, weights untouched, when the line crosses none (Moller-Trumbore, scalar)."""
    best, best_s = -1, np.inf
    for t in candidates:
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        e1x, e1y, e1z = pts[b, 0] - pts[a, 0], pts[b, 1] - pts[a, 1], pts[b, 2] - pts[a, 2]
        e2x, e2y, e2z = pts[c, 0] - pts[a, 0], pts[c, 1] - pts[a, 1], pts[c, 2] - pts[a, 2]
        px, py, pz = n[1] * e2z - n[2] * e2y, n[2] * e2x - n[0] * e2z, n[0] * e2y - n[1] * e2x
        det = e1x * px + e1y * py + e1z * pz
        if abs(det) < 1e-30:
            continue
        tx, ty, tz = o[0] - pts[a, 0], o[1] - pts[a, 1], o[2] - pts[a, 2]
        u = (tx * px + ty * py + tz * pz) / det
        qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
        v = (n[0] * qx + n[1] * qy + n[2] * qz) / det
        tol = 1e-12
        if u < -tol or v < -tol or u + v > 1.0 + tol:
            continue
        dist = abs((e2x * qx + e2y * qy + e2z * qz) / det)
        if dist < best_s:
            best, best_s = t, dist
            wa, wb, wc = max(1.0 - u - v, 0.0), max(u, 0.0), max(v, 0.0)
            total = wa + wb + wc
            weights[0], weights[1], weights[2] = wa / total, wb / total, wc / total
    return best


@nb.njit(**JIT)
def _interpolated_normal(normals, tris, t, w, out):
    for d in range(3):
        out[d] = w[0] * normals[tris[t, 0], d] + w[1] * normals[tris[t, 1], d] + \
            w[2] * normals[tris[t, 2], d]
    norm = np.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
    for d in range(3):
        out[d] /= norm


class Surface(NamedTuple):
    """Where a point contact can lie: a mesh's rest surface near the contact."""

    rest: np.ndarray         # (N, 3) rest positions [m]
    normals: np.ndarray      # (N, 3) unit rest vertex normals (empty for a coarse one)
    tris: np.ndarray         # (T, 3) triangles
    candidates: np.ndarray   # (C,) int64: the triangles searched


class PointFound(NamedTuple):
    """What `point_under` writes: the held nodes and weights, and the coarse weights."""

    nodes: np.ndarray           # (3,) int64: the triangle's nodes of nonzero weight
    weights: np.ndarray         # (3,) float64: their squared weights, normalised
    coarse_weights: np.ndarray  # (3,) float64: where the line crosses the coarse surface


@nb.njit(**JIT)
def point_under(fine, coarse, tip, out):
    """The contact point of `tip`: the point p of the fine rest surface whose interpolated
    normal line passes through the tip (tip = p + along n(p); the closest point, where a
    convex surface's closest point would jump from face to face under a vertex, started
    from and refined by a few casts along n). Writes its triangle's nodes of nonzero weight
    and their weights into out.nodes, out.weights, and the weights where the same line
    crosses the coarse surface into out.coarse_weights; returns (their count, along,
    n (3,), the coarse triangle, the sum of the squared weights)."""
    rest, normals, tris, candidates = fine.rest, fine.normals, fine.tris, fine.candidates
    w = np.empty(3)
    t = contact_point(rest, tris, candidates, tip, w)
    normal = np.empty(3)
    trial = np.empty(3)
    for _ in range(4):
        _interpolated_normal(normals, tris, t, w, normal)
        got = cast_onto(rest, tris, candidates, tip, normal, trial)
        if got < 0:
            break
        change = abs(trial[0] - w[0]) + abs(trial[1] - w[1]) + abs(trial[2] - w[2]) \
            if got == t else 1.0
        t = got
        w[0], w[1], w[2] = trial[0], trial[1], trial[2]
        if change < 1e-13:
            break
    _interpolated_normal(normals, tris, t, w, normal)
    tri = cast_onto(coarse.rest, coarse.tris, coarse.candidates, tip, normal,
                    out.coarse_weights)
    if tri < 0:
        tri = contact_point(coarse.rest, coarse.tris, coarse.candidates, tip,
                            out.coarse_weights)
    for k in range(3):   # a cast through a vertex of a curved mesh: the nodal press
        if w[k] < 1e-9:
            w[k] = 0.0
    total = w[0] + w[1] + w[2]
    for k in range(3):
        w[k] /= total
    count = 0
    point = np.zeros(3)
    squares = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    for k in range(3):
        if w[k] > 0.0:
            i = tris[t, k]
            out.nodes[count] = i
            out.weights[count] = w[k] * w[k] / squares
            count += 1
            for d in range(3):
                point[d] += w[k] * rest[i, d]
    along = (tip[0] - point[0]) * normal[0] + (tip[1] - point[1]) * normal[1] + \
        (tip[2] - point[2]) * normal[2]
    w2 = 0.0
    for k in range(count):
        w2 += out.weights[k] * out.weights[k]
    return count, along, normal, tri, w2
