"""The divergence guard: a state gone bad is reset, never stepped on or sent to the hand."""
import math

import numpy as np

from hapticsub_ros.core.springs import state_energy


class DivergenceGuard:
    """Says when the simulator must reset: a non-finite force, or (every `every` steps) a
    non-finite state or an energy above `energy_limit` [J] (default: every node displaced
    by 10 element sizes, sum(Kh) (10 L)^2 / 2, the linear springs' energy: a stiffening
    tissue's energy, `state_energy` under its laws, reaches the same joules at a shallower
    depth, some 5 cm for the shipped liver_relaxing pressed at one node, where its force
    would be kilonewtons)."""

    def __init__(self, coarse, element_size, energy_limit=None, *, every=16):
        self.energy_limit = energy_limit
        self.default_limit = 0.5 * float(coarse.node_kh.sum()) * (10 * element_size) ** 2
        self.every = int(every)
        self.checks = 0      # steps checked since the start (or `restart`): the state's turn

    def restart(self):
        """Count the steps from zero again (the state is checked on every `every`-th)."""
        self.checks = 0

    def check(self, force, cfg):
        """True when this step, which gave `force` (3,) [N] in configuration `cfg`,
        diverged (the state itself is checked every `every` steps)."""
        self.checks += 1
        if not (math.isfinite(force[0]) and math.isfinite(force[1])
                and math.isfinite(force[2])):
            return True
        return self.checks % self.every == 0 and self.diverged(cfg.model, cfg.state)

    def diverged(self, model, state):
        """True when `state` is non-finite or its energy under `model` passed the limit."""
        if not np.isfinite(state.node_pos).all() or not np.isfinite(state.node_vel).all():
            return True
        limit = self.default_limit if self.energy_limit is None else self.energy_limit
        u, t = state_energy(model, state)
        return not u + t <= limit
