"""The nodes' main-function pattern (nodes/runner.py): how a start-up ends."""
import signal

import pytest

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.nodes import runner

CONTEXT_GONE = "parameter 'tissue.name': Failed to publish: publisher's context is invalid"


def _spin(factory, interrupts):
    import rclpy
    saved = signal.getsignal(signal.SIGINT)
    rclpy.init()
    try:
        return runner._spin(factory, 'simulation', ['simulation'], interrupts)
    finally:
        signal.signal(signal.SIGINT, saved)
        rclpy.try_shutdown()


@pytest.mark.parametrize('error', [SystemExit(CONTEXT_GONE), HapticsubError(CONTEXT_GONE),
                                   RuntimeError(CONTEXT_GONE)])
def test_a_start_up_a_ctrl_c_cut_short_exits_zero(error, capsys):
    """A Ctrl-C while the node is built (a CI run: during numba's cache load, where the
    KeyboardInterrupt was dropped inside a ctypes callback): rclpy's handler shuts the
    context down, the node's next parameter declaration fails and says so in its own
    line. That is an interrupted start-up: exit 0, not a bad parameter."""
    import rclpy
    interrupts = runner._Interrupts()

    def factory():
        interrupts.count += 1     # our handler counted it; its KeyboardInterrupt was lost
        rclpy.shutdown()          # rclpy's handler
        raise error
    assert _spin(factory, interrupts) == 0
    err = capsys.readouterr().err
    assert 'interrupted during start-up' in err and 'context is invalid' not in err


@pytest.mark.parametrize('error', [SystemExit("parameter 'rings' must be in [0, 3], got 7"),
                                   HapticsubError("scene 'nowhere' not found")])
def test_a_bad_start_up_without_a_ctrl_c_still_says_why_and_exits_one(error, capsys):
    interrupts = runner._Interrupts()

    def factory():
        raise error
    assert _spin(factory, interrupts) == 1
    assert str(error) in capsys.readouterr().err
