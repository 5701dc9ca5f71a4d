"""Stability runs shared by the stability benchmark and its pytest cases.

One run: a flat patch (3 rings, L = 30 mm, Kh = k, Km = q k with q = 1 unless given, node
mass m, damping ratio 0.5 for a home spring: D = sqrt(k m)) pressed at its centre to `depth` at `speed`, then held; stepped
with `h` by one integrator. Judged: finite state; energy and peak force bounded. The bounds
allow for inertia: a fast press on heavy nodes reaches depth before the rest of the mesh has
moved, so the held node can feel up to the "pinned" force (every other node still at rest),
more than the static one; and the stylus gives the held node its kinetic energy m v^2 / 2.
Energy <= ENERGY_FACTOR x (max(static, pinned) energy + m v^2 / 2), peak force
<= FORCE_FACTOR x max(static, pinned) force + FORCE_MARGIN. Also the settled force against
the static solution and the cost per step. `law` (core/laws.py) makes the springs
stiffening; the bounds are then those of the stiffening statics.
"""
import time

import numpy as np

from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.laws import LINEAR
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh
from hapticsub_ros.core.springs import mesh_energy
from hapticsub_ros.core.statics.statics import node_force, press_force

L = 0.03
ENERGY_FACTOR = 10.0
FORCE_FACTOR = 1.5
FORCE_MARGIN = 0.1  # [N]
_STATIC = {}


def patch(k, m, q=1.0, law=LINEAR):
    v, f = flat_patch(3, L)
    return make_mesh(v, f, kh=k, km=q * k, mass=m, damping=float(np.sqrt(k * m)),
                     source='stability', law=law)


def static(k, depth, q=1.0, law=LINEAR):
    """(static force [N], static energy [J], pinned force [N], pinned energy [J]).

    Static: the equilibrium. Pinned: only the held node moved, every other at rest. With
    Km = q Kh neither shape depends on Kh = k, so all four are k / 60 times those at
    Kh = 60 N/m (a stiffening law's forces and energies are proportional to k too).
    """
    key = (round(depth, 12), q, law)
    if key not in _STATIC:
        mesh = patch(60.0, 1e-3, q, law)
        f, res = press_force(mesh, 0, depth)
        m = mesh.copy()
        m.node_pos = res.pos
        pinned = mesh.copy()
        pinned.node_pos[0, 2] -= depth
        _STATIC[key] = (float(np.linalg.norm(f)), mesh_energy(m)[0],
                        float(np.linalg.norm(node_force(pinned, pinned.node_pos, 0))),
                        mesh_energy(pinned)[0])
    return tuple(v * k / 60.0 for v in _STATIC[key])


def run(k, m, h, depth, speed, method, *, max_steps=1500, substeps=None, q=1.0, law=LINEAR):
    """Press and hold; return a dict of the verdicts and measurements."""
    mesh = patch(k, m, q, law)
    stepper = Stepper(mesh, h, method=method, substeps=substeps)
    f_static, u_static, f_pinned, u_pinned = static(k, depth, q, law)
    # The stylus drives the held node at `speed`: its kinetic energy is input, not growth.
    f_bound = max(f_static, f_pinned)
    u_bound = max(u_static, u_pinned) + 0.5 * m * speed ** 2
    start = mesh.node_rest[0].copy()
    ramp_steps = max(1, int(np.ceil(depth / speed / h)))
    peak_force, peak_energy, settled = 0.0, 0.0, False
    force = np.zeros(3)
    t0 = time.perf_counter()
    steps = 0
    with np.errstate(all='ignore'):
        for steps in range(1, ramp_steps + max_steps + 1):
            frac = min(1.0, steps / ramp_steps)
            force = stepper.step(0, start + np.array([0.0, 0.0, -depth * frac]))
            if not np.isfinite(force).all() or not np.isfinite(mesh.node_pos).all():
                break
            u, t = mesh_energy(mesh)
            peak_energy = max(peak_energy, u + t)
            peak_force = max(peak_force, float(np.linalg.norm(force)))
            if peak_energy > 1e3 * ENERGY_FACTOR * u_bound:
                break
            if frac == 1.0 and np.abs(mesh.node_vel).max() * h < 1e-9 * depth:
                settled = True
                break
    cost_us = (time.perf_counter() - t0) / steps * 1e6
    finite = bool(np.isfinite(force).all() and np.isfinite(mesh.node_pos).all())
    bounded = finite and peak_energy <= ENERGY_FACTOR * u_bound
    force_ok = finite and peak_force <= FORCE_FACTOR * f_bound + FORCE_MARGIN
    error = abs(np.linalg.norm(force) / f_static - 1.0) if settled else float('nan')
    return {'stable': bounded and force_ok, 'finite': finite, 'energy_bounded': bounded,
            'force_bounded': force_ok, 'settled': settled, 'force_error': error,
            'cost_us': cost_us, 'method': stepper.method, 'substeps': stepper.substeps,
            'peak_force': peak_force, 'static_force': f_static, 'pinned_force': f_pinned}
