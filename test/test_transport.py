"""The package's DDS transport (nodes/transport.py): UDPv4 only, the user's reach kept, the
user's own choice left alone; and the deafness watch's verdicts (nodes/deaf_watch.py)."""
import glob
import os
import subprocess
import sys
import time

import pytest

from ros_helpers import ROOT, start, stop

from hapticsub_ros.nodes import transport
from hapticsub_ros.nodes.deaf_watch import DeafWatch


def configured(**env):
    env = {k: str(v) for k, v in env.items()}
    said = transport.configure(env)
    return env, said


def test_localhost_becomes_the_udp_profile_of_the_same_reach():
    env, said = configured(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == transport.profile_path('localhost_udp')
    assert os.path.isfile(env['FASTRTPS_DEFAULT_PROFILES_FILE']) and 'UDPv4' in said
    env, _ = configured(ROS_AUTOMATIC_DISCOVERY_RANGE='localhost', ROS_STATIC_PEERS='10.0.0.2')
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == transport.profile_path(
        'localhost_udp_static_peers')


@pytest.mark.parametrize('reach', ['SUBNET', 'SYSTEM_DEFAULT', ''])
def test_other_ranges_get_the_udp_profile(reach):
    env, _ = configured(ROS_AUTOMATIC_DISCOVERY_RANGE=reach)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == transport.profile_path('udp')
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == reach


@pytest.mark.parametrize('own', [
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/lab/profile.xml'},
    {'FASTDDS_BUILTIN_TRANSPORTS': 'SHM'},
    {'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'HAPTICSUB_DDS_TRANSPORT': 'fastdds'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'},
])
def test_the_users_own_choice_is_left_alone(own):
    before = dict(own, ROS_AUTOMATIC_DISCOVERY_RANGE=own.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                             'LOCALHOST'))
    env, _ = configured(**before)
    assert {k: v for k, v in env.items() if not k.startswith('HAPTICSUB_DDS_TRANSPORT_')} \
        == before


def test_a_profile_in_the_working_folder_is_the_users(tmp_path, monkeypatch):
    (tmp_path / transport.CWD_PROFILE).write_text('<profiles/>')
    monkeypatch.chdir(tmp_path)
    env, said = configured(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'user' in said


def test_configure_is_idempotent_and_undo_restores():
    env, said = configured(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=7)
    again = dict(env)
    assert transport.configure(again) == said and again == env
    assert transport.undo(env) == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                   'ROS_DOMAIN_ID': '7'}


def test_a_bad_choice_names_the_variable():
    with pytest.raises(SystemExit, match='HAPTICSUB_DDS_TRANSPORT'):
        configured(HAPTICSUB_DDS_TRANSPORT='tcp')


def _open_files(pid):
    """What the process's file descriptors point to."""
    targets = set()
    for fd in glob.glob(f'/proc/{pid}/fd/*'):
        try:
            targets.add(os.readlink(fd))
        except OSError:
            pass
    return targets


def _shared_memory_files(pid):
    """Fast DDS shared-memory files the process maps or holds open."""
    maps = {line.split()[-1] for line in open(f'/proc/{pid}/maps')
            if '/dev/shm/fastrtps' in line}
    return maps | {t for t in _open_files(pid) if t.startswith('/dev/shm/fastrtps')}


def _udp_addresses(pid):
    """Local IPv4 addresses of the UDP sockets the process holds (/proc/net/udp)."""
    inodes = {t[8:-1] for t in _open_files(pid) if t.startswith('socket:[')}
    found = set()
    with open(f'/proc/{pid}/net/udp') as f:
        next(f)
        for line in f:
            fields = line.split()
            if fields[9] in inodes:
                hexaddr = fields[1].split(':')[0]
                found.add('.'.join(str(int(hexaddr[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


def _started_node(env):
    """A simulation node (haptics-only scene) started from `env` as a user starts it, once
    it spins (its 'DDS transport' line, after 'ready')."""
    from hapticsub_ros.tools.relay import node
    proc = subprocess.Popen(node('simulation', scene='haptics_only'), env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60.0
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if 'DDS transport' in line:
            return proc, lines
    stop(proc)
    raise AssertionError(f'the simulation never got ready: {lines}')


@pytest.mark.dds
def test_a_node_started_with_localhost_discovery_uses_udp_on_localhost_only():
    """From the environment a user sets (LOCALHOST), the node itself applies the package's
    transport: no Fast DDS shared-memory file, UDP sockets on 127.0.0.1 only. With
    HAPTICSUB_DDS_TRANSPORT=fastdds the same start maps shared memory (the check can fail)."""
    user = transport.undo(os.environ)
    assert user['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    for choice, shared in (('udp', False), ('fastdds', True)):
        proc, lines = _started_node(dict(user, HAPTICSUB_DDS_TRANSPORT=choice))
        try:
            files, addresses = _shared_memory_files(proc.pid), _udp_addresses(proc.pid)
        finally:
            stop(proc)
        assert bool(files) == shared, (choice, files)
        if not shared:
            assert addresses == {'127.0.0.1'}, addresses
            assert any('DDS transport: UDPv4 on localhost' in line for line in lines), lines


def test_the_watch_finds_deafness_only_when_matched_sending_and_quiet():
    s = 1_000_000_000
    watch = DeafWatch(2.0, max_after_s=5.0)
    assert watch.check(0, matched=True, sending=True) is None
    assert watch.check(int(1.9 * s), matched=True, sending=True) is None
    watch.answered(int(1.9 * s))
    assert watch.check(int(3.8 * s), matched=True, sending=True) is None
    assert 'nothing came back for 2.0 s' in watch.check(int(3.9 * s), matched=True,
                                                          sending=True)
    # Not matched, or not sending: no verdict, and the quiet time starts again.
    assert watch.check(10 * s, matched=False, sending=True) is None
    assert watch.check(11 * s, matched=True, sending=False) is None
    assert watch.check(12 * s, matched=True, sending=True) is None
    assert watch.check(int(13.9 * s), matched=True, sending=True) is None
    # A rebuild that did not help: twice the wait, at most max_after_s; an answer resets.
    watch.rebuilt()
    assert watch.check(20 * s, matched=True, sending=True) is None
    assert watch.check(int(23.9 * s), matched=True, sending=True) is None
    assert watch.check(24 * s, matched=True, sending=True) is not None
    watch.rebuilt()
    watch.rebuilt()
    assert watch.after_ns == 5 * s
    watch.answered(30 * s)
    assert watch.after_ns == 2 * s


@pytest.mark.dds
@pytest.mark.parametrize('reach', ['LOCALHOST', 'SUBNET'])
@pytest.mark.parametrize('publisher', ['ours', 'theirs'])
def test_nodes_on_the_udp_transport_talk_to_ros_tools_on_fast_dds_default(reach, publisher):
    """docs/nodes.md: a process on the package's transport and one on Fast DDS's own default
    (shared memory and UDP, what `ros2 topic echo` uses) hear each other, both ways, with
    either discovery range."""
    user = dict(transport.undo(os.environ), ROS_AUTOMATIC_DISCOVERY_RANGE=reach)
    ours = dict(user)
    transport.configure(ours)
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' in ours
    theirs = dict(user, HAPTICSUB_DDS_TRANSPORT='fastdds')
    pub_env, sub_env = (ours, theirs) if publisher == 'ours' else (theirs, ours)
    topic = f'transport_check_{os.getpid()}_{reach}_{publisher}'
    pub = start([sys.executable, os.path.join(ROOT, 'test', 'pub_child.py'), topic],
                env=pub_env)
    try:
        sub = subprocess.run([sys.executable, os.path.join(ROOT, 'test', 'sub_child.py'),
                              topic, '3', '30'], env=sub_env, capture_output=True, text=True,
                             timeout=60)
    finally:
        stop(pub)
    assert sub.returncode == 0, (sub.stdout, sub.stderr)
