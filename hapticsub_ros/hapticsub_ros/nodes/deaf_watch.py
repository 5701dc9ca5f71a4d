"""When the device driver's ROS side has gone deaf, decided without rclpy (tested offline).

Deaf: a simulation is matched both ways (it subscribes to our poses, we to its wrenches or
force models), our poses go out, and nothing has come back for `after_s`. A simulation
answers every pose it accepts (nodes/simulation_node.py), so a working one is never quiet
that long while poses flow. The remedy is a fresh participant (nodes/runner.py, the
rebuild); the force is zero meanwhile, since the force loop ramps a stale model out on its
own (devices/force_process.py). A verdict that the rebuild did not cure (the answers stay
away) comes again only after twice the wait, up to `max_after_s`: a simulation that drops
every pose for a reason of its own (a stale-pose gate with clocks apart) costs a rebuild a
minute, not a rebuild loop. An answer resets the wait.

All times are the caller's monotonic clock [ns].
"""


class DeafWatch:
    """The verdict of `check`; `answered` at every wrench or model that arrives."""

    def __init__(self, after_s, max_after_s=60.0):
        self.base_ns = int(after_s * 1e9)
        self.max_ns = int(max(after_s, max_after_s) * 1e9)
        self.after_ns = self.base_ns
        self.matched_since = None    # when matched-and-sending began (None: not now)
        self.last_answer = None
        self.verdicts = 0            # how many times it found the ROS side deaf

    def answered(self, now_ns):
        self.last_answer = now_ns
        self.after_ns = self.base_ns

    def check(self, now_ns, *, matched, sending):
        """None, or the reason (one line) why the ROS side is deaf now."""
        if not (matched and sending):
            self.matched_since = None
            return None
        if self.matched_since is None:
            self.matched_since = now_ns
        quiet_since = self.matched_since if self.last_answer is None else \
            max(self.matched_since, self.last_answer)
        quiet_ns = now_ns - quiet_since
        if quiet_ns < self.after_ns:
            return None
        self.verdicts += 1
        return (f'a simulation is matched and our poses go out, but nothing came back for '
                f'{quiet_ns * 1e-9:.1f} s')

    def rebuilt(self):
        """After a new participant: wait for a new match, and twice as long this time."""
        self.matched_since = None
        self.last_answer = None
        self.after_ns = min(2 * self.after_ns, self.max_ns)
