"""Test harness: DDS isolation per test session, a fresh rclpy context, match waiting.

Every pytest session gets its own ROS_DOMAIN_ID (0-101), derived from the process id and the
start time so that parallel runs on one machine differ, and discovery stays on localhost.
Child processes started by tests inherit both through os.environ.
"""
import os
import signal
import subprocess
import sys
import time
import warnings

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'test'))


def session_domain_id(pid, now_ns):
    """Return a ROS domain id in 1-101 derived from a process id and a start time."""
    return 1 + (pid * 7919 + now_ns // 1_000_000) % 101


if 'HAPTICSUB_TEST_DOMAIN' not in os.environ:
    os.environ['HAPTICSUB_TEST_DOMAIN'] = str(session_domain_id(os.getpid(), time.time_ns()))
os.environ['ROS_DOMAIN_ID'] = os.environ['HAPTICSUB_TEST_DOMAIN']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)

# The tests send SIGINT to the nodes as a user's Ctrl-C reaches a foreground program. A
# suite started in the background (`cmd &` without job control, nohup) inherits SIGINT
# ignored, and so would every node it starts: a node then rightly ignores an early Ctrl-C.
# Restore Python's handler here, so that children start with the default disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def clean_fastdds_shm():
    """Remove Fast DDS shared-memory files that no live process holds (`fastdds shm clean`,
    the vendor's tool, which checks each file's lock): killed nodes leave theirs in
    /dev/shm, and the kill tests kill 100 peers a session. Best effort."""
    tool = os.path.join(os.path.dirname(sys.executable), 'fastdds')
    if not os.path.exists(tool):
        warnings.warn(f'{tool} not found: stale Fast DDS shared-memory files are not cleaned')
        return
    try:
        subprocess.run([tool, 'shm', 'clean'], capture_output=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        warnings.warn(f'fastdds shm clean failed: {exc}')


@pytest.fixture(scope='session', autouse=True)
def _fastdds_shm_clean():
    clean_fastdds_shm()
    yield
    clean_fastdds_shm()


try:
    from hypothesis import settings as _hypothesis_settings
    # CI runs the fuzz tests with a fixed derivation of examples (a red build must be
    # reproducible); locally they explore. No example database is written into the tree.
    _hypothesis_settings.register_profile('ci', derandomize=True, database=None)
    _hypothesis_settings.register_profile('dev', database=None)
    _hypothesis_settings.load_profile('ci' if os.environ.get('CI') else 'dev')
except ImportError:  # pragma: no cover - hypothesis is in requirements.txt
    pass


@pytest.fixture
def ros_context():
    """A fresh, initialised rclpy Context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
