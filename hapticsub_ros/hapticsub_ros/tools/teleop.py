"""The teleoperation chain offline: device script -> delayed network -> simulation -> delayed
network -> the hand's force loop, in exact 1 ms ticks (no ROS, no wall clock).

It measures what the hand feels against the static force at the device's current position
(the coarse mesh's force curve at the depth of the hand now), for `echo` and `local`, with
a one-way delay and message loss: the numbers of docs/benchmarks/latency.md, "Force at the
hand under network delay" (benchmarks/bench_latency.py --delay), and the tests of the local
model. The DDS test with a delaying relay (test_local_model.py) checks the same on the
nodes.
"""
from dataclasses import dataclass
import math

import numpy as np

from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.sim.force_curve import ForceCurve, model_of
from hapticsub_ros.core.sim.simulator import build_simulator
from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.devices.hand import HandForce
from hapticsub_ros.devices.scripted import ScriptedStylus


@dataclass
class ChainResult:
    """Per-tick series of one run, and its figures."""

    t: np.ndarray          # [s]
    position: np.ndarray   # (n, 3) [m]
    force: np.ndarray      # (n, 3) commanded [N]
    reference: np.ndarray  # (n, 3) static force at the position then [N]
    peak: float            # largest |reference| [N]
    rms_error: float       # [N]
    max_error: float       # [N]
    energy: float          # energy given to the hand over the run [J] (<= 0: passive)
    cycle_energy: list     # the same per press-release cycle [J]

    def row(self):
        return {'rms_pct': 100 * self.rms_error / self.peak,
                'max_pct': 100 * self.max_error / self.peak,
                'energy_mj': 1e3 * self.energy,
                'worst_cycle_mj': 1e3 * max(self.cycle_energy) if self.cycle_energy else 0.0}


def energy_to_hand(position, force):
    """W = sum F_k . (x_{k+1} - x_k) [J]: what the device gave the hand (independent of the
    passivity observer, which sums the same inside the loop)."""
    return float(np.einsum('ij,ij->', force[:-1], np.diff(position, axis=0)))


def run_chain(*, scene='flat_patch', tissue='', trajectory='press', delay_ms=0.0,
              loss=0.0, mode='local', passivity=True, depth=0.015, ramp_s=0.5, hold_s=0.5,
              cycles=1, seed=0, sweep_length=0.04, max_force=8.0, timeout_s=0.05, ramp_down_s=0.1):
    """Run the chain; the one-way delay is rounded to whole ticks, each message is lost with
    probability `loss` (both ways, independently)."""
    sc = load_scene(scene)
    ts = load_tissue(tissue or sc.tissue)
    sim = build_simulator(sc, ts)
    coarse = sim.coarse
    node = sc.contact_node
    curve = ForceCurve.of_node(coarse, node)
    script = ScriptedStylus.for_scene(sc, trajectory=trajectory, depth=depth, ramp_s=ramp_s,
                                      hold_s=hold_s, frequency_hz=1.0 / (2 * ramp_s + hold_s),
                                      cycles=cycles, sweep_length=sweep_length)
    point, normal, radius = script.point, script.normal, script.surface_radius
    hand = HandForce(ForceCommand(max_force=max_force, timeout_s=timeout_s,
                                  ramp_s=ramp_down_s), mode=mode, passivity=passivity)
    rng = np.random.default_rng(seed)
    lag = int(round(delay_ms))               # ticks of 1 ms
    tick_ns = 1_000_000
    t0 = 1_700_000_000_000_000_000
    to_sim, to_hand = {}, {}                 # arrival tick -> messages
    xs, fs = [], []
    k = 0
    while True:
        now = t0 + k * tick_ns
        sample = script.read(now)
        if sample is None:
            break
        x = sample.position
        # The pose leaves now; it reaches the simulation `lag` ticks later (or never).
        if rng.random() >= loss:
            to_sim.setdefault(k + lag, []).append((now, x.copy()))
        for stamp, tip in to_sim.pop(k, ()):
            force = sim.step(tip, stamp * 1e-9)
            if force is None:
                continue
            model = model_of(sim, curve, tip, force, stamp)
            # The answer leaves at the next tick (the step's own time), and travels back.
            if rng.random() >= loss:
                to_hand.setdefault(k + 1 + lag, []).append((model, force.copy()))
        for model, force in to_hand.pop(k, ()):
            hand.set_model(model, now)
            hand.set_wrench(force, now)
        fs.append(np.array(hand.update(now, x)))
        xs.append(x.copy())
        k += 1
    position, force = np.array(xs), np.array(fs)
    s = coarse.node_rest[node]
    depths = (s - position) @ normal
    if radius:   # the hemisphere's surface: the depth below the sphere through `point`
        centre = point - radius * normal
        depths = radius - np.linalg.norm(position - centre, axis=1)
        dirs = (position - centre) / np.linalg.norm(position - centre, axis=1)[:, None]
    else:
        dirs = np.broadcast_to(normal, position.shape)
    reference = np.array([curve.force(d) for d in depths])[:, None] * dirs
    err = np.linalg.norm(force - reference, axis=1)
    peak = float(np.linalg.norm(reference, axis=1).max())
    # Cycles: from one time the hand leaves the tissue to the next.
    outside = depths <= 0.0
    edges = np.flatnonzero(outside[1:] & ~outside[:-1]) + 1
    starts = np.concatenate([[0], edges])
    cycle_energy = [energy_to_hand(position[a:b + 1], force[a:b + 1])
                    for a, b in zip(starts[:-1], starts[1:])]
    return ChainResult(t=np.arange(len(position)) * 1e-3, position=position, force=force,
                       reference=reference, peak=peak,
                       rms_error=float(math.sqrt(np.mean(err ** 2))), max_error=float(err.max()),
                       energy=energy_to_hand(position, force), cycle_energy=cycle_energy)
