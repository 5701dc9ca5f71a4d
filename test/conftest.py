"""Test harness: DDS isolation per test session, a fresh rclpy context, match waiting.

Every pytest session claims its own block of ROS domain ids within 1-100 (a lock file held
for the session, so that parallel runs on one machine differ), and discovery stays on
localhost. Child processes started by tests inherit both through os.environ.
"""
import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import warnings

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'test'))


# ROS domain ids 0-101 only: above 101 a participant's ports fall into Linux's ephemeral
# range (32768-60999), where another socket can hold them. A session claims a block of
# DOMAINS_PER_SESSION consecutive ids by holding an exclusive lock on the block's file for
# its whole life, so two pytest sessions running at once on this machine never share one.
DOMAINS_PER_SESSION = 4
BLOCKS = 101 // DOMAINS_PER_SESSION           # ids 1-100, block b: 4b + 1 ... 4b + 4
LOCK_DIR = os.path.join(tempfile.gettempdir(), 'hapticsub-test-domains')
_held_lock = None                              # the open lock file, kept for the session


def claim_domain_block(start_hint):
    """Lock the first free block from `start_hint` on; return its first domain id (1-97).
    The lock is released when the process ends, however it ends."""
    global _held_lock
    os.makedirs(LOCK_DIR, exist_ok=True)
    for k in range(BLOCKS):
        block = (start_hint + k) % BLOCKS
        handle = open(os.path.join(LOCK_DIR, f'block-{block}.lock'), 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held_lock = handle
        return DOMAINS_PER_SESSION * block + 1
    raise RuntimeError(f'all {BLOCKS} test domain blocks in {LOCK_DIR} are held')


def fresh_domain(k):
    """The session's k-th spare domain id (k = 1 .. DOMAINS_PER_SESSION - 1): a domain no
    earlier test of this session used, for tests that must not meet its dead peers."""
    if not 1 <= k < DOMAINS_PER_SESSION:
        raise ValueError(f'spare domain {k} out of 1-{DOMAINS_PER_SESSION - 1}')
    return int(os.environ['HAPTICSUB_TEST_DOMAIN']) + k


if 'HAPTICSUB_TEST_DOMAIN' not in os.environ:
    os.environ['HAPTICSUB_TEST_DOMAIN'] = str(claim_domain_block(os.getpid() % BLOCKS))
os.environ['ROS_DOMAIN_ID'] = os.environ['HAPTICSUB_TEST_DOMAIN']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
# The transport the nodes apply to themselves (nodes/transport.py: UDPv4 on localhost, no
# shared memory), for the test process's own participants and the helpers it starts too.
# (HAPTICSUB_DDS_TRANSPORT=fastdds runs the suite on Fast DDS's default, for comparison.)
for _key in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS',
             'HAPTICSUB_DDS_TRANSPORT_APPLIED', 'HAPTICSUB_DDS_TRANSPORT_SAVED'):
    os.environ.pop(_key, None)
from hapticsub_ros.nodes import transport as _transport  # noqa: E402 - after the variables
_transport.configure()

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


@pytest.fixture(scope='session')
def demo_run(tmp_path_factory):
    """The README's main job (`hapticsub demo`), run once a session for the tests that look at
    what it did: (CompletedProcess with its output, its output folder)."""
    from ros_helpers import executable
    out = tmp_path_factory.mktemp('demo') / 'demo'
    result = subprocess.run([executable('hapticsub'), 'demo', '--out', str(out)],
                            env=dict(os.environ), capture_output=True, text=True, timeout=300)
    return result, out
