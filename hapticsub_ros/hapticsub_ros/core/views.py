"""What the rest of the package reads of a `Simulator` (`simulator.py`): its contact, its
configuration and mesh, its table and spread, its instruments by name. The state lives in
the simulator; these are views of it.
"""
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.springs import state_energy


class SimulatorViews:
    """What the rest of the package reads of a `Simulator` (its state lives there)."""

    @property
    def contact(self):
        """The coarse node the (first) instrument's contact is at, -1 for none."""
        return self.instruments[0].tracker.node

    @property
    def filter(self):
        """The (first) instrument's input filter."""
        return self.instruments[0].filter

    @property
    def tracker(self):
        """The (first) instrument's contact tracker."""
        return self.instruments[0].tracker

    @property
    def holder(self):
        """What the (first) instrument holds with (`contacts.py`, `ball.py`)."""
        return self.instruments[0].holder

    @property
    def chooser(self):
        """The (first) instrument's ring chooser (rings: auto), else None."""
        return self.instruments[0].chooser

    @property
    def ring_count(self):
        """Rings of the (first) instrument's contact area now."""
        return self.instruments[0].ring_count

    @property
    def contact_kind(self):
        """'node' or 'point' (`choices.CONTACTS`); a ball (`tool_radius` > 0) holds instead."""
        return self.contact_choice

    @property
    def config(self):
        """The current configuration (`configurations.Configuration`)."""
        return self.configs.current

    @property
    def mesh(self):
        """The current configuration's mesh: rest geometry, its built constants, and its
        state's positions and velocities (the same arrays)."""
        return self.configs.current.mesh

    def positions(self):
        """(N, 3) node positions of the current configuration [m] (a copy)."""
        return self.configs.current.state.node_pos.copy()

    @property
    def armed(self):
        """False after a re-anchor (or a reset from outside) until the tip has been outside
        the tissue: no contact can start meanwhile."""
        return self.filter.armed

    @property
    def scales(self):
        """The calibrated table (rings, x / L, valence, node=) -> (K'h / Kh, K'm / Km)."""
        return self.table.scales

    @scales.setter
    def scales(self, table):
        self.table.scales = table

    @property
    def point_spread(self):
        """The point contact's spread s(|w|^2, x / L)."""
        return getattr(self.holder, 'spread', None)

    @point_spread.setter
    def point_spread(self, spread):
        for inst in self.instruments:
            inst.holder.spread = spread

    def instrument(self, name):
        """The index of the instrument called `name`; InputError for an unknown name."""
        for i, inst in enumerate(self.instruments):
            if inst.name == name:
                return i
        raise InputError(f"instrument '{name}': not one of this simulator's "
                               f'{[i.name for i in self.instruments]}')

    def diverged(self):
        """True when the state is non-finite or its energy passed the limit."""
        cfg = self.config
        return self.guard.diverged(cfg.model, cfg.state)

    def energy(self):
        """(potential, kinetic) energy of the current state [J], at the constants stepped."""
        cfg = self.config
        return state_energy(cfg.model, cfg.state)
