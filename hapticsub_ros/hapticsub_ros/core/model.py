"""The structures the step kernels take: model, state, held set, solver settings, work.

After warp.sim's `Model` / `State`: what a configuration of the tissue is (topology and
constants, never written while stepping) apart from where it is (positions, velocities,
the implicit step's warm start). Each is a NamedTuple of arrays, which numba takes as one
argument, so that a kernel takes a few named structures instead of twenty slots:

- `TissueModel`: rest geometry, masses, constants and the node-to-edge incidence;
- `TissueState`: positions, velocities and the warm start, advanced in place;
- `Held`: the nodes held by the contact, their weights and the target of their weighted
  point (one node of weight 1: a held node; a triangle's nodes: a point between nodes);
- `StepSettings`: the step's scalars (time step, sub-steps, CG tolerances);
- `CGWork`, `SymplecticWork`, `ActiveSet`, `Sleep`: the steps' work arrays, the set of
  nodes that move and how it is refreshed.

`fast(kernel)` calls a compiled kernel without numba's per-call type dispatch, which costs
about 1 us for every five arrays a NamedTuple holds (its fields are typed in Python).
"""
from operator import is_
from typing import NamedTuple

import numpy as np
# numba's own C type fingerprint: no public API has it (numba 0.68.1); `fast` says why.
from numba._dispatcher import compute_fingerprint as fingerprint


class TissueModel(NamedTuple):
    """One mesh configuration's fixed structure and constants (paper section 2)."""

    node_rest: np.ndarray         # (N, 3) float64: rest positions x0 [m]
    node_mass: np.ndarray         # (N,) float64: masses m [kg]
    node_kh: np.ndarray           # (N,) float64: home-spring constants Kh [N/m]
    node_damping: np.ndarray      # (N,) float64: velocity damping D [N s/m]
    edge_nodes: np.ndarray        # (E, 2) int32: end nodes of each mesh spring, i < j
    edge_rest_length: np.ndarray  # (E,) float64: rest lengths r [m]
    edge_km: np.ndarray           # (E,) float64: mesh-spring constants Km [N/m]
    inc_offsets: np.ndarray       # (N + 1,) int64: node i's edges at inc_edges[o[i]:o[i+1]]
    inc_edges: np.ndarray         # (2E,) int32: edge ids, grouped by node
    # The spring laws (`laws.py`); the defaults are linear and elastic, and every kernel
    # takes the linear expressions where b == 0 and leaves out relaxation where p == 0.
    home_b: float = 0.0           # home-spring stiffening b_h [1/m]
    mesh_b: float = 0.0           # mesh-spring stiffening b_m [-]
    relax_part: float = 0.0       # p = 1 - Kh_inf / Kh: the part of f_e that relaxes
    relax_tau: float = 1.0        # relaxation time tau [s]


_NO_RELAX = np.zeros((0, 3))


class TissueState(NamedTuple):
    """Where a configuration is; the step advances it in place."""

    node_pos: np.ndarray   # (N, 3) float64: positions x [m]
    node_vel: np.ndarray   # (N, 3) float64: velocities v [m/s]
    node_dv: np.ndarray    # (N, 3) float64: the implicit step's last velocity change [m/s]
    # (N, 3) float64: each node's Maxwell-arm force q [N] (`laws.py`), read and written
    # only when the model relaxes (relax_part > 0); (0, 3) for an elastic tissue.
    node_relax: np.ndarray = _NO_RELAX


def tissue_state(model, pos, vel):
    """A `TissueState` of `model` on these position and velocity arrays (used in place):
    the warm start zeroed, and the Maxwell arms at rest where the model relaxes."""
    relax = np.zeros_like(pos) if model.relax_part > 0.0 else _NO_RELAX
    return TissueState(pos, vel, np.zeros_like(pos), relax)


_NO_PLANES = np.zeros((0, 6))
_NO_GROUPS = np.zeros((0, 2), dtype=np.int64)
_NO_GROUP_OUT = np.zeros((0, 9))
#: The columns of a ball's `Held.planes` after the normal n_k (columns 0-2).
GOAL, START, PUSH = 3, 4, 5
#: The columns of `Held.groups`: where a group's nodes end, and its kind (POINT or BALL).
END, KIND = 0, 1
POINT_GROUP, BALL_GROUP = 0, 1
#: The columns of `Held.group_out`: a point group's target (0-2), the group's reaction
#: [N] (3-5), where a point group's point was at the step's start (6-8).
TARGET, REACTION, BEGIN = 0, 3, 6


class Held(NamedTuple):
    """What the contact holds: the point y = sum_k weights[k] x[nodes[k]] goes to `target`;
    or, with `planes` given (a ball tool), each node k on a plane of its own.

    The weights are normalised (|weights| = 1), so that the constraint's projector on the
    held nodes is P = I - w w^T; one node of weight 1 is a node held at `target` (P zeroes
    its row). No node: nothing held.

    Ball (planes of shape (k, 6)): node k's coordinate along its unit normal
    n_k = planes[k, 0:3] goes to planes[k, GOAL] (n_k . x_k = goal: the ball's surface, n_k
    pointing from the ball's centre to the node), its tangential motion free: k
    one-dimensional constraints, the projector P_k = I - n_k n_k^T per node (frictionless
    sliding). `weights` and `target` are then not read; planes[k, START] is the step's
    scratch (n_k . x_k at its start) and planes[k, PUSH] its output, the node's push on the
    ball -n_k . f_k [N] (`held.reaction`). One array for all of it: each array of a
    NamedTuple costs its unboxing on every call of a kernel.

    Several instruments (`groups` of shape (G, 2), G >= 1): the nodes are G consecutive
    groups, group g ending at groups[g, END] (exclusive), each a point of its own (its
    weights normalised over the group, its target group_out[g, TARGET:TARGET + 3]) or a
    ball's nodes (groups[g, KIND] == BALL_GROUP, their rows of `planes`, which then has a
    row for every node). No node is in two groups, so that the groups' projectors act on
    disjoint nodes and commute. Each group's reaction goes to
    group_out[g, REACTION:REACTION + 3]. `target` is then not read. No groups (the
    default): one group of every node, as above.
    """

    nodes: np.ndarray     # (k,) int64: held nodes
    weights: np.ndarray   # (k,) float64: their weights, |weights| = 1 (per group)
    target: np.ndarray    # (3,) float64: where the weighted point goes [m]
    planes: np.ndarray = _NO_PLANES   # (k, 6) ball: n_k, goal [m], start [m], push [N]
    groups: np.ndarray = _NO_GROUPS   # (G, 2) int64: END, KIND per group; (0, 2): one
    group_out: np.ndarray = _NO_GROUP_OUT   # (G, 9): TARGET, REACTION, BEGIN per group


class StepSettings(NamedTuple):
    """The scalars of one step."""

    h: float              # time step [s]
    substeps: int         # symplectic sub-steps of h / substeps
    damped: bool          # False when every D is 0: the damping term is left out
    cg_tol: float         # CG: relative residual
    cg_force_tol: float   # CG: absolute residual as a force [N]
    cg_max_iter: int      # CG: iteration cap
    # A stiffening tissue's symplectic step takes its sub-steps from its state at each
    # step's start (`symplectic.adapted_substeps`): the linear frequency bounds of its home
    # and mesh springs, omega^2 [rad^2/s^2] (Gershgorin rows max Kh / m, max 2 sum Km / m),
    # which their tangent factors scale; 0, 0: `substeps` as given.
    omega_home2: float = 0.0
    omega_mesh2: float = 0.0


class CGWork(NamedTuple):
    """The implicit step's work arrays (contents meaningful within one step only)."""

    force: np.ndarray      # (N, 3): f, the internal forces [N]
    res: np.ndarray        # (N, 3): the CG residual r [N s]
    zvec: np.ndarray       # (N, 3): the preconditioned residual z = diag(A)^-1 r
    pvec: np.ndarray       # (N, 3): the search direction p
    qvec: np.ndarray       # (N, 3): A p (K v while assembling)
    diag: np.ndarray       # (N, 3): diag(A), A = M + h D + h^2 K
    edge_a: np.ndarray     # (E,): each edge's transverse stiffness max(0, c) [N/m]
    edge_g: np.ndarray     # (E,): each edge's axial term Km r / l^3 [N/m^3]
    edge_vec: np.ndarray   # (E, 3): each edge's d = x_j - x_i [m]
    home: np.ndarray       # (N, 5): a stiffening home spring's block c I + w u u^T as
    #                        c, w, u (`laws.home_terms`); (0, 5) for linear home springs
    held_flag: np.ndarray  # (N,) int8: 1 at the held nodes during a step, else 0
    sums: np.ndarray       # (3,): |P b|^2, r . z, r . r of the first residual


class ActiveSet(NamedTuple):
    """The nodes that move in a step and the edges touching them; the lists are valid up
    to `size` = (nodes, edges)."""

    nodes: np.ndarray      # (N,) int32: active nodes, the first size[0]
    edges: np.ndarray      # (E,) int32: edges touching them, the first size[1]
    size: np.ndarray       # (2,) int64: (node count, edge count)


class Sleep(NamedTuple):
    """How the active set is refreshed (`active.update_active`)."""

    mark: np.ndarray          # (N,) int64: mark[i] == gen[0] for members
    gen: np.ndarray           # (1,) int64: the current generation
    old: np.ndarray           # (N,) int32: the previous set, while it is refreshed
    adj_offsets: np.ndarray   # (N + 1,) int64: node adjacency CSR offsets
    adj_nodes: np.ndarray     # (2E,) int32: node adjacency CSR neighbours
    tol: float                # sleeping threshold [m] (displacement and one-step travel)
    rings: int                # rings of nodes added around those that move


class SymplecticWork(NamedTuple):
    """The symplectic step's work array."""

    force: np.ndarray      # (N, 3): the spring forces [N]
    start: np.ndarray      # (3,): where the held point was at the step's start [m]


NO_NODES = np.zeros(0, dtype=np.int64)


def nothing_held():
    """The empty held set (a free step)."""
    return Held(NO_NODES, np.zeros(0), np.zeros(3))


def node_held(node, target):
    """One node held at `target` (3,) [m]."""
    return Held(np.array([node], dtype=np.int64), np.ones(1),
                np.asarray(target, dtype=np.float64))


def ball_held(k):
    """A ball's `Held` of k nodes to fill (normals and goals of `planes`), weights 1."""
    return Held(np.zeros(k, dtype=np.int64), np.ones(k), np.zeros(3), np.zeros((k, 6)))


def grouped_held(k, kinds):
    """A `Held` of k nodes in len(kinds) groups (`kinds`: POINT_GROUP or BALL_GROUP each)
    to fill: nodes, weights, the groups' ends, targets and planes."""
    groups = np.zeros((len(kinds), 2), dtype=np.int64)
    groups[:, KIND] = kinds
    planes = np.zeros((k, 6)) if BALL_GROUP in kinds else _NO_PLANES
    return Held(np.zeros(k, dtype=np.int64), np.ones(k), np.zeros(3), planes, groups,
                np.zeros((len(kinds), 9)))


def full_active_set(n_nodes, n_edges):
    """Every node and edge active."""
    return ActiveSet(nodes=np.arange(n_nodes, dtype=np.int32),
                     edges=np.arange(n_edges, dtype=np.int32),
                     size=np.array([n_nodes, n_edges], dtype=np.int64))


def sleep_set(n_nodes, adjacency, tol, rings):
    """The bookkeeping of an active set that sleeps from `tol` [m] on, `rings` rings wide
    (`adjacency`: the node adjacency CSR)."""
    offsets, adjacent = adjacency
    return Sleep(mark=np.zeros(n_nodes, dtype=np.int64), gen=np.zeros(1, dtype=np.int64),
                 old=np.zeros(n_nodes, dtype=np.int32), adj_offsets=offsets,
                 adj_nodes=adjacent, tol=float(tol), rings=int(rings))


def cg_work(n_nodes, n_edges, *, stiffening_home=False):
    """Zeroed CG work arrays for a mesh of this size (`stiffening_home`: with the home
    springs' blocks)."""
    vec = lambda: np.zeros((n_nodes, 3))  # noqa: E731
    return CGWork(force=vec(), res=vec(), zvec=vec(), pvec=vec(), qvec=vec(), diag=vec(),
                  edge_a=np.zeros(n_edges), edge_g=np.zeros(n_edges),
                  edge_vec=np.zeros((n_edges, 3)),
                  home=np.zeros((n_nodes if stiffening_home else 0, 5)),
                  held_flag=np.zeros(n_nodes, dtype=np.int8),
                  sums=np.zeros(3))


class fast:
    """A compiled kernel called without numba's per-call type dispatch.

    numba's dispatcher types a NamedTuple's fields in Python on every call (about 1 us for
    five arrays). Here an argument that is the same object as in the last call keeps its
    type (a NamedTuple cannot be changed, nor can its arrays' dtype and rank by our code);
    any other argument's type is told by numba's own C fingerprint (what the dispatcher
    keys its type cache on), and the compiled entry point is taken only when every
    fingerprint equals the one it was compiled for. Otherwise the call goes through the
    dispatcher, which compiles or loads what it needs, and its entry point is taken from
    then on.
    """

    __slots__ = ('kernel', '_entry', '_args', '_keys')

    def __init__(self, kernel):
        self.kernel = kernel
        self._entry = self._args = self._keys = None

    def __call__(self, *args):
        last = self._args
        if last is not None and len(args) == len(last):
            if all(map(is_, args, last)):
                return self._entry(*args)
            if all(a is b or fingerprint(a) == key for a, b, key in zip(args, last, self._keys)):
                self._args = args
                return self._entry(*args)
        out = self.kernel(*args)
        types = tuple(self.kernel.typeof_pyval(a) for a in args)
        compiled = self.kernel.overloads.get(types)
        if compiled is None:
            self._entry = self._args = self._keys = None
        else:
            self._entry, self._args = compiled.entry_point, args
            self._keys = tuple(fingerprint(a) for a in args)
        return out
