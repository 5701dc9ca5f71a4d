"""Helpers for DDS tests: wait for graph matches instead of sleeping; run node processes."""
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # the colcon workspace
PACKAGE_DIR = os.path.join(ROOT, 'hapticsub_ros')          # the ament_python package
INTERFACES_DIR = os.path.join(ROOT, 'hapticsub_interfaces')  # its messages' package
BIN = os.path.dirname(sys.executable)


def wait_for(predicate, *, timeout_s=10.0, spin=None, period_s=0.01):
    """Poll `predicate()` (calling `spin()` between polls) until true or the timeout.

    Returns True when the predicate held, False at the timeout.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        if spin is not None:
            spin()
        else:
            time.sleep(period_s)
    return bool(predicate())


def wait_for_match(endpoint, *, timeout_s=10.0, spin=None):
    """Wait until a publisher has a subscriber, or a subscription a publisher."""
    if hasattr(endpoint, 'get_subscription_count'):
        return wait_for(lambda: endpoint.get_subscription_count() > 0,
                        timeout_s=timeout_s, spin=spin)
    return wait_for(lambda: endpoint.get_publisher_count() > 0, timeout_s=timeout_s, spin=spin)


def executable(name):
    """Path of a console script installed in the test interpreter's environment."""
    return os.path.join(BIN, name)


def start(args, env=None, **kwargs):
    """Start a process with the whole environment (default os.environ) passed through (the
    ROS wheels' bootstrapper needs LD_LIBRARY_PATH and its guard variable together)."""
    return subprocess.Popen(args, env=dict(os.environ if env is None else env),
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def stop(proc, *, timeout_s=10.0):
    """Send SIGINT to a process started by this test and return (code, stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(2)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err
