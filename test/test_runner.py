"""The nodes' main-function pattern (nodes/runner.py): how a start-up ends."""
import signal

import pytest

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.nodes import runner

CONTEXT_GONE = "parameter 'tissue.name': Failed to publish: publisher's context is invalid"


def spin_node(factory, interrupts):
    import rclpy
    saved = signal.getsignal(signal.SIGINT)
    rclpy.init()
    try:
        return runner.spin_node(factory, 'simulation', ['simulation'], interrupts)
    finally:
        signal.signal(signal.SIGINT, saved)
        rclpy.try_shutdown()


class RCLError(RuntimeError):
    """Stands for rclpy's own RCLError (the runner tells it by its type's name)."""


@pytest.mark.parametrize('error', [SystemExit(CONTEXT_GONE), HapticsubError(CONTEXT_GONE),
                                   RCLError('failed to create publisher: context is invalid'),
                                   KeyboardInterrupt()])
def test_a_start_up_a_ctrl_c_cut_short_exits_zero(error, capsys):
    """A Ctrl-C while the node is built (during numba's cache load, where the
    KeyboardInterrupt can be dropped inside a ctypes callback): rclpy's handler shuts the
    context down, and the node's next rclpy call fails, in rclpy's own error or in the
    node's line that reports it. That is an interrupted start-up: exit 0."""
    import rclpy
    interrupts = runner.Interrupts()

    def factory():
        interrupts.count += 1     # our handler counted it; its KeyboardInterrupt was lost
        rclpy.shutdown()          # rclpy's handler
        raise error
    assert spin_node(factory, interrupts) == 0
    err = capsys.readouterr().err
    assert 'context is invalid' not in err and 'Traceback' not in err


def test_a_node_created_after_the_ctrl_c_shut_rclpy_down_exits_zero(capsys):
    """The real sequence, not a stand-in: rclpy's SIGINT handler shut the default context
    down (rclpy.try_shutdown replaces it by an uninitialised one), then the node's creation
    raises rclpy's NotInitializedException: an interrupted start-up, exit 0, one line."""
    import rclpy
    interrupts = runner.Interrupts()

    def factory():
        interrupts.count += 1
        rclpy.try_shutdown()
        return rclpy.create_node('too_late')
    assert spin_node(factory, interrupts) == 0
    assert 'Traceback' not in capsys.readouterr().err


@pytest.mark.parametrize('error', [RuntimeError('a bug in the node'), ValueError('bad shape'),
                                   HapticsubError("scene 'nowhere' not found")])
def test_an_error_the_ctrl_c_did_not_cause_is_one_line_and_exit_one(error, capsys):
    """After a Ctrl-C too, an error that is not rclpy's shutdown is reported, not hidden."""
    import rclpy
    interrupts = runner.Interrupts()

    def factory():
        interrupts.count += 1
        rclpy.shutdown()
        raise error
    assert spin_node(factory, interrupts) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(error) in err[0], err


@pytest.mark.parametrize('error', [SystemExit("parameter 'rings' must be in [0, 3], got 7"),
                                   HapticsubError("scene 'nowhere' not found"),
                                   RuntimeError('a bug in the node')])
def test_a_bad_start_up_without_a_ctrl_c_still_says_why_and_exits_one(error, capsys):
    interrupts = runner.Interrupts()

    def factory():
        raise error
    assert spin_node(factory, interrupts) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(error) in err[0], err


def test_once_spinning_a_ctrl_c_is_counted_not_raised():
    """The handler raises only during start-up: inside an executor's callback a raised
    KeyboardInterrupt is logged as FATAL with a traceback."""
    interrupts = runner.Interrupts()
    with pytest.raises(KeyboardInterrupt):
        interrupts(signal.SIGINT, None)
    interrupts.raising = False
    interrupts(signal.SIGINT, None)
    assert interrupts.count == 2


def test_a_callback_that_fails_because_the_context_went_down_ends_quietly():
    """A Ctrl-C's handler shuts rclpy's context down while the executor still runs a timer:
    its publish fails; that ends the call, not in a FATAL line. Before the shutdown, and for
    any other error, the error propagates."""
    import rclpy

    class RCLError(RuntimeError):
        pass

    def publish():
        raise RCLError('Failed to publish: publisher\'s context is invalid')

    def broken():
        raise ValueError('a bug')
    rclpy.init()
    try:
        with pytest.raises(RCLError):
            runner.until_shutdown(publish)()
    finally:
        rclpy.try_shutdown()
    assert runner.until_shutdown(publish)() is None
    with pytest.raises(ValueError):
        runner.until_shutdown(broken)()


def _start_up_ends_at_once(capsys):
    """runner.run returns 0 with its interrupted line, never building the node."""
    built = []
    saved = signal.getsignal(signal.SIGINT)
    try:
        assert runner.run(lambda: built.append(1), name='simulation', doc='',
                          args=['simulation']) == 0
    finally:
        signal.signal(signal.SIGINT, saved)
    assert built == [] and runner.INTERRUPTED in capsys.readouterr().err


def test_a_ctrl_c_lost_in_the_console_scripts_imports_still_ends_the_start_up(capsys):
    """Python drops a KeyboardInterrupt raised inside some callbacks (importlib's module-lock
    weakref callback among them); the venv guard's handler, or the package's, counts the
    Ctrl-C, and run() ends the start-up before anything is built."""
    import subprocess
    import sys
    import hapticsub_ros
    # A fresh interpreter of the environment: the .pth guard's handler counts a Ctrl-C;
    # importing the package keeps it (it replaces only Python's default).
    code = ('import os, signal, sys, time, hapticsub_ros\n'
            'assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler\n'
            'try:\n    os.kill(os.getpid(), signal.SIGINT)\n    time.sleep(5)\n'
            'except KeyboardInterrupt:\n'
            '    print(getattr(sys, hapticsub_ros.SIGINTS_SEEN, 0))')
    fresh = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           timeout=60)
    assert fresh.stdout.strip() == '1', (fresh.stdout, fresh.stderr)
    with pytest.raises(KeyboardInterrupt):
        hapticsub_ros.counting_default_handler(signal.SIGINT, None)
    assert getattr(sys, hapticsub_ros.SIGINTS_SEEN) >= 1
    _start_up_ends_at_once(capsys)
    assert getattr(sys, hapticsub_ros.SIGINTS_SEEN) == 0   # read once


def test_a_ctrl_c_the_venvs_guard_counted_before_the_runner_ends_the_start_up(capsys,
                                                                               monkeypatch):
    """The count is the process's own (sys), never inherited by the processes it starts."""
    import os
    import subprocess
    import sys
    from hapticsub_ros.nodes.sigint_guard import SEEN
    monkeypatch.setattr(sys, SEEN, 1, raising=False)
    child = subprocess.run([sys.executable, '-c', f'import sys; print(getattr(sys, {SEEN!r}, 0))'],
                           capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert child.stdout.strip() == '0', child.stderr
    _start_up_ends_at_once(capsys)
