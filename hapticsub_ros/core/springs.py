"""numba kernels of the mass-spring model: forces, energy, stiffness (paper eq. 1-2).

Equation of motion of node i (DESIGN.md):
    m_i a_i = -D_i v_i - Kh_i (x_i - x0_i)
              + sum_j Km_ij (|x_j - x_i| - r_ij) (x_j - x_i) / |x_j - x_i| + f_ext_i

Scatter-adds over edges are serial (no prange race). Every kernel adds into `out`.
"""
import numba as nb
import numpy as np

JIT = dict(cache=True, nogil=True, fastmath=False, error_model='numpy')


@nb.njit(**JIT)
def add_home_forces(pos, rest, kh, out):
    """out_i += -Kh_i (x_i - x0_i)   (home springs, paper section 2)."""
    for i in range(pos.shape[0]):
        for d in range(3):
            out[i, d] -= kh[i] * (pos[i, d] - rest[i, d])


@nb.njit(inline='always', **JIT)
def spring_pull(pos, i, j, rest_len, km):
    """Km (l - r) (x_j - x_i) / l: the pull of the spring ij on node i [N] (eq. 2)."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    l2 = dx * dx + dy * dy + dz * dz
    if l2 <= 0.0:
        return 0.0, 0.0, 0.0
    c = km * (1.0 - rest_len / np.sqrt(l2))
    return c * dx, c * dy, c * dz


@nb.njit(inline='always', **JIT)
def add_pair(out, i, j, fx, fy, fz):
    """out_i += f, out_j -= f (a spring's equal and opposite forces)."""
    out[i, 0] += fx
    out[i, 1] += fy
    out[i, 2] += fz
    out[j, 0] -= fx
    out[j, 1] -= fy
    out[j, 2] -= fz


@nb.njit(**JIT)
def add_mesh_forces(pos, edges, rest_len, km, out):
    """out_i += Km (l - r) (x_j - x_i)/l, out_j -= the same   (mesh springs, eq. 2)."""
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        fx, fy, fz = spring_pull(pos, i, j, rest_len[e], km[e])
        add_pair(out, i, j, fx, fy, fz)


@nb.njit(**JIT)
def add_damping_forces(vel, damping, out):
    """out_i += -D_i v_i   (velocity damping, paper section 2)."""
    for i in range(vel.shape[0]):
        for d in range(3):
            out[i, d] -= damping[i] * vel[i, d]


@nb.njit(**JIT)
def potential_energy(pos, rest, kh, edges, rest_len, km):
    """U = sum_i Kh_i |x_i - x0_i|^2 / 2 + sum_e Km_e (l_e - r_e)^2 / 2   [J]."""
    u = 0.0
    for i in range(pos.shape[0]):
        d2 = 0.0
        for d in range(3):
            t = pos[i, d] - rest[i, d]
            d2 += t * t
        u += 0.5 * kh[i] * d2
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        stretch = np.sqrt(dx * dx + dy * dy + dz * dz) - rest_len[e]
        u += 0.5 * km[e] * stretch * stretch
    return u


@nb.njit(**JIT)
def kinetic_energy(vel, mass):
    """T = sum_i m_i |v_i|^2 / 2   [J]."""
    t = 0.0
    for i in range(vel.shape[0]):
        t += 0.5 * mass[i] * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
    return t


@nb.njit(**JIT)
def edge_stiffness(pos, edges, rest_len, km, clamp, coef_a, coef_b):
    """Per-edge stiffness block K_e = a I + b b^T (Hessian of Km (l - r)^2 / 2).

    K_e = Km [(1 - r/l) I + (r/l) u u^T] with u the unit edge vector, so a = Km (1 - r/l)
    and b = sqrt(Km r / l) u. With `clamp` the transverse part a is floored at 0, which keeps
    K positive semi-definite under compression (Baraff-Witkin style; Choi & Ko 2002).
    """
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if length <= 0.0:
            coef_a[e] = 0.0
            coef_b[e, 0] = coef_b[e, 1] = coef_b[e, 2] = 0.0
            continue
        ratio = rest_len[e] / length
        a = km[e] * (1.0 - ratio)
        if clamp and a < 0.0:
            a = 0.0
        coef_a[e] = a
        s = np.sqrt(km[e] * ratio) / length
        coef_b[e, 0] = s * dx
        coef_b[e, 1] = s * dy
        coef_b[e, 2] = s * dz


@nb.njit(**JIT)
def stiffness_matvec(x, kh, edges, coef_a, coef_b, out):
    """out = K x with K = diag(Kh) + sum_e K_e (x_i - x_j) assembled (matrix-free)."""
    for i in range(x.shape[0]):
        for d in range(3):
            out[i, d] = kh[i] * x[i, d]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        rx = x[i, 0] - x[j, 0]
        ry = x[i, 1] - x[j, 1]
        rz = x[i, 2] - x[j, 2]
        dot = coef_b[e, 0] * rx + coef_b[e, 1] * ry + coef_b[e, 2] * rz
        a = coef_a[e]
        add_pair(out, i, j, a * rx + dot * coef_b[e, 0], a * ry + dot * coef_b[e, 1],
                 a * rz + dot * coef_b[e, 2])


@nb.njit(**JIT)
def node_spring_force(node, pos, rest, kh, edges, rest_len, km, inc_offsets, inc_edges):
    """Sum of all spring forces on one node: its home spring and its mesh springs [N].

    This is the reaction force of a held contact node (DESIGN.md, Contact).
    `inc_offsets`, `inc_edges` list the edges incident to each node (CSR).
    """
    f = np.empty(3)
    for d in range(3):
        f[d] = -kh[node] * (pos[node, d] - rest[node, d])
    for k in range(inc_offsets[node], inc_offsets[node + 1]):
        e = inc_edges[k]
        i, j = edges[e, 0], edges[e, 1]
        other = j if i == node else i
        fx, fy, fz = spring_pull(pos, node, other, rest_len[e], km[e])
        f[0] += fx
        f[1] += fy
        f[2] += fz
    return f


def incidence_csr(n_nodes, edge_nodes):
    """Edges incident to each node as CSR `(offsets (N+1,) int64, edges (2E,) int32)`."""
    e = np.asarray(edge_nodes, dtype=np.int64)
    ends = np.concatenate([e[:, 0], e[:, 1]])
    ids = np.concatenate([np.arange(len(e)), np.arange(len(e))])
    order = np.argsort(ends, kind='stable')
    offsets = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(ends, minlength=n_nodes), out=offsets[1:])
    return offsets, ids[order].astype(np.int32)


def internal_forces(mesh, *, damping=True):
    """(N, 3) total internal force of a `Mesh` state: home + mesh springs (+ damping) [N]."""
    out = np.zeros_like(mesh.node_pos)
    add_home_forces(mesh.node_pos, mesh.node_rest, mesh.node_kh, out)
    add_mesh_forces(mesh.node_pos, mesh.edge_nodes, mesh.edge_rest_length, mesh.edge_km, out)
    if damping:
        add_damping_forces(mesh.node_vel, mesh.node_damping, out)
    return out


def mesh_energy(mesh):
    """(potential, kinetic) energy of a `Mesh` state [J]."""
    u = potential_energy(mesh.node_pos, mesh.node_rest, mesh.node_kh, mesh.edge_nodes,
                         mesh.edge_rest_length, mesh.edge_km)
    return u, kinetic_energy(mesh.node_vel, mesh.node_mass)
