"""Time integration of the mass-spring model with a held set: the Stepper.

- `symplectic`: semi-implicit Euler in sub-steps (`symplectic.py`).
- `implicit`: linearised backward Euler, one Newton step by Jacobi-preconditioned CG,
  matrix-free, warm-started (`implicit.py`).
- `auto`: from a bound on the highest natural frequency, symplectic sub-steps when few
  suffice, the implicit step otherwise (`choose_method`).

Every step takes the same structures (`model.py`): the tissue model, its state, the held
set, the step's settings, the work arrays and the active set. The reaction of a held set is
sum_k w_k f_k, f_k all spring forces on held node k, its home spring included
(`held.reaction`); for one held node, the force needed to hold it.
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core.step import held as hold
from hapticsub_ros.core.step.active import freeze_inactive, update_active
from hapticsub_ros.core.choices import INTEGRATORS
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.step.implicit import implicit_hold, implicit_step
from hapticsub_ros.core.model import Held, StepSettings, SymplecticWork, cg_work, fast, \
    full_active_set, nothing_held, sleep_set, tissue_state
from hapticsub_ros.core.step.symplectic import omega_parts, stable_substeps as _substeps, \
    symplectic_hold, symplectic_steps

METHODS = INTEGRATORS
# Smallest mesh a Stepper with `threads` steps on the whole-mesh implicit path
# (docs/benchmarks/scaling.md: below it two threads gain nothing).
FULL_MIN_NODES = 5000
_ZERO3 = np.zeros(3)


def _model_of(mesh_or_model):
    """A `model.TissueModel` from a Mesh (its `model()`) or as it is."""
    return mesh_or_model.model() if hasattr(mesh_or_model, 'model') and \
        callable(mesh_or_model.model) else mesh_or_model


def stable_substeps(mesh, h, *, safety=0.8, reach=None):
    """Semi-implicit Euler sub-steps for a stable step of h [s] on a Mesh or TissueModel
    (`symplectic.stable_substeps`; a stiffening tissue's at displacement `reach` [m],
    `stability_reach`)."""
    model = _model_of(mesh)
    return _substeps(model, h, safety=safety, reach=stability_reach(model, reach))


def stability_reach(model, reach=None):
    """The displacement [m] a stiffening tissue's stability bound is taken at: `reach`, or
    by default the mean rest edge length L (x / L = 1, the default table's deepest press);
    0 for linear springs (their bound holds at any depth)."""
    if model.home_b == 0.0 and model.mesh_b == 0.0:
        return 0.0
    return float(np.mean(model.edge_rest_length)) if reach is None else float(reach)


def choose_method(mesh, h, *, safety=0.8, max_substeps=4, reach=None):
    """Pick ('symplectic', n_sub) or ('implicit', 1) so that a step of h [s] is stable.

    Sub-steps as `stable_substeps`; past `max_substeps` the implicit step is cheaper (one
    implicit step with two CG iterations cost about four sub-steps in
    benchmarks/bench_core.py).
    """
    n_sub = stable_substeps(mesh, h, safety=safety, reach=reach)
    if n_sub <= max_substeps:
        return 'symplectic', n_sub
    return 'implicit', 1


class Stepper:
    """Advances one tissue state by haptic steps of `h` with a held set.

    Parameters
    ----------
    mesh : Mesh
        Its state is advanced in place (positions and velocities); its constants are the
        model. (`Stepper.on` takes a model and a state instead.)
    h : float
        Haptic step [s] (1 ms at 1 kHz).
    method : str
        'symplectic', 'implicit' or 'auto' (`choices.INTEGRATORS`).
    substeps : int or None
        Explicit sub-steps; None derives them from the frequency bound.
    cg_tol, cg_force_tol, cg_max_iter : float, float, int
        Relative residual, absolute residual as a force [N] and iteration cap of the
        implicit step's CG.
    active_tol : float or None
        Sleeping threshold [m]: nodes whose displacement and one-step travel stay below it,
        and whose neighbours do too, are left out of the step (`active.py`). None steps
        every node every time (the reference); 0 leaves out only nodes exactly at rest.
    threads : int or None
        Opt-in: numba threads for the whole-mesh implicit path (`fullstep.FullStep`), taken
        while every node is in the step on meshes of at least `full_min_nodes` nodes
        (FULL_MIN_NODES), with the implicit method and at most one node held (`step`; a
        point held between nodes by `step_point` steps with the kernel). None (the
        default) always steps with the one-thread active-set kernel. The two paths agree to
        round-off; with threads the last bits depend on their number. Threads share the
        cores with the rest of the machine: on a loaded host two threads were slower than
        one (docs/benchmarks/scaling.md).
    stiffest : TissueModel or None
        A model whose constants bound every constant this one will be given (a subdivided
        area's calibrated K'h, K'm): the method and sub-steps are chosen for it. None: the
        model itself.
    reach : float or None
        A stiffening tissue's method and sub-steps are chosen for its tangent stiffness at
        this displacement [m] (`stability_reach`; None: one element size).
    """

    def __init__(self, mesh, h=1e-3, *, method='auto', substeps=None, cg_tol=1e-6,
                 cg_force_tol=1e-7, cg_max_iter=100, active_tol=None, threads=None,
                 stiffest=None, reach=None):
        self.mesh = mesh
        model = mesh.model()
        self._setup(model, tissue_state(model, mesh.node_pos, mesh.node_vel), h, method,
                    substeps, (cg_tol, cg_force_tol, cg_max_iter), active_tol, threads,
                    (stiffest, reach))

    @classmethod
    def on(cls, model, state, h=1e-3, **options):
        """A Stepper of a `model.TissueModel` and its `model.TissueState` (advanced in
        place); `options` as the constructor's."""
        self = cls.__new__(cls)
        self.mesh = None
        self._setup(model, state, h, options.pop('method', 'auto'),
                    options.pop('substeps', None),
                    (options.pop('cg_tol', 1e-6), options.pop('cg_force_tol', 1e-7),
                     options.pop('cg_max_iter', 100)), options.pop('active_tol', None),
                    options.pop('threads', None),
                    (options.pop('stiffest', None), options.pop('reach', None)))
        if options:
            raise TypeError(f'Stepper.on: unknown options {sorted(options)}')
        if model.relax_part > 0.0 and state.node_relax.shape != state.node_pos.shape:
            raise InputError('Stepper.on: a relaxing model needs the state\'s Maxwell arms '
                             f'(node_relax of shape {state.node_pos.shape}, got '
                             f'{state.node_relax.shape}: model.tissue_state makes them)')
        return self

    def _setup(self, model, state, h, method, substeps, cg, active_tol, threads, stiffest):
        if method not in METHODS:
            raise InputError(f"integrator must be one of {METHODS}, got {method!r}")
        if threads is not None and not 1 <= int(threads) <= nb.config.NUMBA_NUM_THREADS:
            raise InputError(f'threads must be 1-{nb.config.NUMBA_NUM_THREADS} '
                             f'(NUMBA_NUM_THREADS) or None, got {threads!r}')
        self.model, self.state = model, state
        self.h = float(h)
        self.requested = method
        stiffest, reach = stiffest      # (model or None, displacement [m] or None)
        bound = model if stiffest is None else stiffest
        if method == 'auto':
            self.method, self.substeps = choose_method(bound, self.h, reach=reach)
        elif method == 'symplectic':
            self.method = 'symplectic'
            self.substeps = stable_substeps(bound, self.h, reach=reach) if substeps is None \
                else int(substeps)
        else:
            self.method, self.substeps = 'implicit', 1
        adaptive = _adaptive(self, bound, model, substeps)
        self.settings = StepSettings(
            h=self.h, substeps=int(self.substeps),
            damped=bool(np.any(model.node_damping)), cg_tol=float(cg[0]),
            cg_force_tol=float(cg[1]), cg_max_iter=int(cg[2]), **adaptive)
        self.h_max = self.h
        self._settings = {self.h: self.settings}   # by step length (`use_step`)
        n, e = len(model.node_rest), len(model.edge_nodes)
        implicit = self.method == 'implicit'
        self.work = cg_work(n, e, stiffening_home=model.home_b != 0.0) if implicit else \
            SymplecticWork(np.zeros((n, 3)), np.zeros(3))
        # The warm start's search direction, zeroed where a node falls asleep (the
        # symplectic step keeps none: its force buffer stands in).
        self._direction = self.work.pvec if implicit else self.work.force
        self.active_tol = active_tol
        self.active = full_active_set(n, e)
        self.sleep = None
        if active_tol is not None:
            from hapticsub_ros.core.surface.mesh import adjacency_csr
            # A symplectic sub-step moves a disturbance one ring; the implicit solve couples
            # all nodes but its reach decays geometrically per ring: three rings keep the
            # step within ~1e-9 of the full solve at contact onset (test_integrators).
            self.sleep = sleep_set(n, adjacency_csr(n, model.edge_nodes), active_tol,
                                   self.substeps if self.method == 'symplectic' else 3)
        self.threads = None if threads is None else int(threads)
        self.full_min_nodes = FULL_MIN_NODES
        self._full = None
        # Each Stepper's own fast calls: its arguments are the same objects step after step.
        self._kernel = fast(implicit_step if implicit else symplectic_steps)
        self._held_kernel = fast(implicit_hold if implicit else symplectic_hold)
        self._update, self._freeze = fast(update_active), fast(freeze_inactive)
        self._reaction, self._normalise = fast(hold.reaction), fast(hold.normalise)
        self._one = Held(np.zeros(1, dtype=np.int64), np.ones(1), np.zeros(3))
        self._points = {}
        self._free = nothing_held()
        self.last_cg_iterations = 0

    def use_step(self, h):
        """Step by h [s] from now on, at most the step the method and its sub-steps were
        chosen for (a shorter step stays stable): several instruments' poses share the
        haptic period."""
        if h != self.settings.h:
            if not 0.0 < h <= self.h_max * (1.0 + 1e-12):
                raise InputError(f'a step of {h!r} s: at most {self.h_max} s here')
            if h not in self._settings:   # sub-steps no longer than those chosen for h_max
                base = self._settings[self.h_max]
                self._settings[h] = base._replace(h=float(h), substeps=max(
                    1, math.ceil(base.substeps * h / self.h_max - 1e-9)))
            self.settings, self.h = self._settings[h], float(h)

    @property
    def cg_tol(self):
        """The implicit step's relative CG residual."""
        return self.settings.cg_tol

    @property
    def damped(self):
        """False when every D is 0: the step has no damping term."""
        return self.settings.damped

    @property
    def n_active(self):
        """Nodes in the last step's active set."""
        return int(self.active.size[0])

    @property
    def n_active_edges(self):
        """Edges in the last step's active set."""
        return int(self.active.size[1])

    def wake_all(self):
        """Put every node back in the active set (after the state was changed outside)."""
        n = len(self.model.node_rest)
        self.active.nodes[:] = np.arange(n, dtype=np.int32)
        self.active.size[0] = n
        if self.active_tol is not None:
            self._refresh(self._free)

    def _refresh(self, held):
        n_old = self._update(self.model, self.state, held, self.h, self.active, self.sleep)
        self._freeze(self.sleep, n_old, self.state, self._direction)

    def step(self, contact=-1, target=None):
        """Advance one haptic step holding node `contact` at `target` (3,) [m]; return the
        (3,) reaction force on it [N]. With contact = -1 the mesh moves freely and the
        returned force is zero."""
        if contact < 0:
            self.advance(self._free)
            return _ZERO3.copy()
        return self.hold(self.node_held(contact, target))

    def step_point(self, nodes, weights, offset):
        """Advance one haptic step holding a point between nodes: the nodes' weighted
        displacement sum_k w_k (x_k - x0_k), w = weights / |weights|, at `offset` (3,) [m].
        Returns the reaction sum_k w_k f_k [N] (f_k: all spring forces on node k).

        One node of weight 1 is `step(node, x0 + offset)`. With barycentric weights of a
        point in a triangle the point's dimple moves with it; normalised by |weights| the
        nodes share the press so that a tissue whose nodes stand on their home springs takes
        the same force at a node and between nodes (`point_spread.py`).
        """
        return self.hold(self.point_held(nodes, weights, offset))

    def hold(self, held):
        """Advance one haptic step holding `held` (a `model.Held`); its reaction [N]."""
        if self.active_tol is not None:
            self._refresh(held)
        if self.threads is not None and _whole_mesh(self, held):
            self.last_cg_iterations = _full_step(self, held)
            return self._reaction(self.model, self.state, held)
        force, it = self._held_kernel(self.model, self.state, held, self.settings, self.work,
                                      self.active)
        if self.method == 'implicit':
            self.last_cg_iterations = it
        return force

    def node_held(self, node, target):
        """The `model.Held` of one node at `target` (3,) [m] (its buffers reused)."""
        held = self._one
        held.nodes[0] = node
        held.target[:] = target
        return held

    def held_buffer(self, k):
        """A `model.Held` of k nodes to fill, the same object for every step."""
        held = self._points.get(k)
        if held is None:
            held = self._points[k] = Held(np.zeros(k, dtype=np.int64), np.zeros(k),
                                          np.zeros(3))
        return held

    def point_held(self, nodes, weights, offset):
        """The `model.Held` of `step_point` (its buffers reused from step to step)."""
        held = self.held_buffer(len(nodes))
        held.nodes[:] = nodes
        self._normalise(self.model.node_rest, held.nodes, np.asarray(weights, dtype=np.float64),
                   np.asarray(offset, dtype=np.float64), held.weights, held.target)
        return held

    def advance(self, held):
        """One step holding `held` (a `model.Held`, weights normalised)."""
        if self.active_tol is not None:
            self._refresh(held)
        if _whole_mesh(self, held):
            self.last_cg_iterations = _full_step(self, held)
            return
        it = self._kernel(self.model, self.state, held, self.settings, self.work,
                          self.active)
        if self.method == 'implicit':
            self.last_cg_iterations = it

    def reaction_point(self, nodes, weights):
        """sum_k weights[k] f_k over `nodes`, f_k all spring forces on node k [N]: the
        reaction of a held point (`step_point`; weights already normalised)."""
        held = Held(np.asarray(nodes, dtype=np.int64), np.asarray(weights, dtype=np.float64),
                    np.zeros(3))
        return self._reaction(self.model, self.state, held)

    def reaction(self, contact):
        """Sum of all spring forces on node `contact` in the current state [N]."""
        return self.reaction_point([contact], [1.0])


def _adaptive(stepper, bound, model, substeps):
    """A stiffening tissue's symplectic step with derived sub-steps takes more of them where
    its state needs more than those chosen at the stability reach (`stepper.substeps`, the
    floor: `symplectic.adapted_substeps`), beyond that depth: the frequency bounds of
    `bound`'s springs. Else nothing to add. (A sleeping active set keeps the rings of the
    sub-steps at the reach: deeper, a sub-step's disturbance can pass them.)"""
    if stepper.method != 'symplectic' or substeps is not None or \
            (model.home_b == 0.0 and model.mesh_b == 0.0):
        return {}
    home, mesh = omega_parts(_model_of(bound))
    return dict(omega_home2=float(home), omega_mesh2=float(mesh))


def _full_step(stepper, held):
    """The implicit step on every node, a slab of the mesh a thread (`fullstep`)."""
    from hapticsub_ros.core.step.fullstep import FullStep
    if stepper._full is None:
        stepper._full = FullStep(stepper.model, stepper.threads)
    ambient = nb.get_num_threads()
    if ambient != stepper.threads:   # numba's setting is the calling thread's own
        nb.set_num_threads(stepper.threads)
    try:
        return stepper._full.step(stepper.model, stepper.state, held, stepper.settings)
    finally:
        if ambient != stepper.threads:
            nb.set_num_threads(ambient)


def _whole_mesh(stepper, held):
    """True when the next step of `held` goes the whole-mesh path (`Stepper`'s `threads`):
    the implicit method, every node active on a large mesh, at most one node held, linear
    elastic springs (the slabs' kernels have no other law)."""
    model = stepper.model
    return stepper.threads is not None and stepper.method == 'implicit' and \
        model.home_b == 0.0 and model.mesh_b == 0.0 and model.relax_part == 0.0 and \
        stepper.active.size[0] == len(stepper.model.node_rest) and \
        len(stepper.model.node_rest) >= stepper.full_min_nodes and len(held.nodes) <= 1 and \
        held.planes.shape[0] == 0 and held.groups.shape[0] == 0
