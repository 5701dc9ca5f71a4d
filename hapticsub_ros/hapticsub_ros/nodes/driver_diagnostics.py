"""The device driver's diagnostics and counts (a mixin of driver_node.DeviceDriver): one
DiagnosticArray a second on /diagnostics, with real thresholds (stats.health)."""
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray

from hapticsub_ros.devices import force_process as fp
from hapticsub_ros.nodes import convert
from hapticsub_ros.nodes.stats import health


class DriverDiagnostics:
    """counts, diagnostic_values and publish_diagnostics of the device driver."""

    def counts(self):
        loop = self.loop
        return {'clamped': loop.counter(fp.CLAMPED),
                'dropped': loop.counter(fp.DROPPED) + self.bad_models,
                'passivity_steps': loop.counter(fp.PASSIVE_STEPS),
                'bad_device_samples': loop.counter(fp.BAD_SAMPLES),
                'energy_to_hand_j': loop.energy,
                'force_loop_ticks': loop.counter(fp.TICKS),
                'force_loop_longest_gap_ms': loop.longest_gap_ms}

    def diagnostic_values(self, now_ns):
        """The key-value pairs of one diagnostics message."""
        c = self.counts()
        values = {'pose_rate_hz': self.poses.rate(now_ns),
                  'wrench_rate_hz': self.wrenches.rate(now_ns),
                  'round_trip_p50_us': self.round_trips.percentile(50),
                  'round_trip_p99_us': self.round_trips.percentile(99),
                  'force_model': self.force_model,
                  'commanded_force_n': float(np.linalg.norm(self.loop.output)),
                  'clamped_ticks': c['clamped'],
                  **self.health.values(),
                  'dropped_wrenches_or_models': c['dropped'],
                  'dropped_device_samples': c['bad_device_samples'],
                  'energy_to_hand_j': c['energy_to_hand_j'],
                  'passivity_active_ticks': c['passivity_steps'],
                  'force_loop_longest_gap_ms': c['force_loop_longest_gap_ms']}
        for key in ('peak_force_n', 'continuous_force_n'):
            if key in self.loop.info:
                values[f'device_{key}'] = self.loop.info[key]
        if self.loop.info:
            values['device_servo_errors'] = self.loop.counter(fp.SERVO_ERRORS)
        return values

    def publish_diagnostics(self):
        now_ns = self.get_clock().now().nanoseconds
        values = self.diagnostic_values(now_ns)
        # Ages on the loop's monotonic clock (force_process.py), as the loop judges them.
        last = self.loop.counter(fp.WRENCH_NS) if self.force_model == 'echo' or \
            self.last_model_ns is None else self.last_model_ns
        stale = last > 0 and time.monotonic_ns() - last > self.loop.floats[fp.F_TIMEOUT] * 1e9
        level, message = health(pose_rate_hz=values['pose_rate_hz'],
                                expected_hz=self.rate_hz, wrench_stale=stale,
                                stall_ms=self.health.new_stall_ms(),
                                deaf=self.health.recent_rebuild(time.monotonic_ns()))
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [convert.status(f'hapticsub: {self.get_fully_qualified_name()}',
                                     self.get_fully_qualified_name(), values,
                                     level=level, message=message)]
        self.diag_pub.publish(msg)
