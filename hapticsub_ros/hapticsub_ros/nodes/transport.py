"""The DDS transport of the package's processes: UDPv4 only, no Fast DDS shared memory.

Why (docs/nodes.md, "Transport"): Fast DDS 2.14's shared-memory transport, which these wheels'
rmw_fastrtps always adds with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (an XML profile and
FASTDDS_BUILTIN_TRANSPORTS are both ignored then), blocks a live participant's publish for
0.1-1.7 s after a peer is killed with SIGKILL, and can leave it deaf to later peers
(eProsima/Fast-DDS#5469, #5053). Over UDP a dead peer is a port nobody reads.

`configure(environ)` runs before rclpy.init in every entry point (nodes/runner.py, the tools
that open a participant) and rewrites only this process's environment, which the processes
it starts inherit:

| discovery range (ROS_AUTOMATIC_DISCOVERY_RANGE) | becomes |
| --- | --- |
| LOCALHOST | SUBNET + config/fastdds/localhost_udp.xml: the same reach (127.0.0.1 only, unicast discovery to 127.0.0.1) over UDPv4; with ROS_STATIC_PEERS, localhost_udp_static_peers.xml (listens on every interface, still no multicast) |
| SUBNET, SYSTEM_DEFAULT, unset | config/fastdds/udp.xml: Fast DDS's reach (multicast discovery) over UDPv4 |
| OFF | unchanged |

Every profile also sets a participant lease of 3 s (Fast DDS: 20 s), announced every second:
a killed peer is unmatched 3 s after it died, before the device driver's deafness watch
(deaf_after_s, 4 s) could take it for a live one it cannot hear.

It changes nothing when the user chose for themselves: a profile file
(FASTRTPS_DEFAULT_PROFILES_FILE, FASTDDS_DEFAULT_PROFILES_FILE, DEFAULT_FASTRTPS_PROFILES.xml in
the working folder), FASTDDS_BUILTIN_TRANSPORTS, RMW_FASTRTPS_USE_QOS_FROM_XML, another
RMW_IMPLEMENTATION, or HAPTICSUB_DDS_TRANSPORT=fastdds (Fast DDS's own default, shared memory
included: what the package did before, kept for comparison).
"""
import json
import os

CHOICE = 'HAPTICSUB_DDS_TRANSPORT'          # 'udp' (default) or 'fastdds'
CHOICES = ('udp', 'fastdds')
APPLIED = 'HAPTICSUB_DDS_TRANSPORT_APPLIED'  # what configure() did, for the node's log
SAVED = 'HAPTICSUB_DDS_TRANSPORT_SAVED'      # the variables it changed, as they were (JSON)
USER_SETTINGS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                 'FASTDDS_BUILTIN_TRANSPORTS', 'RMW_FASTRTPS_USE_QOS_FROM_XML')
CWD_PROFILE = 'DEFAULT_FASTRTPS_PROFILES.xml'


def profile_path(name):
    """The shipped Fast DDS profile `name`: config/fastdds/NAME.xml of the source tree, or
    of the install space's share folder (core.config.package_root's rule; not imported
    here, since this runs before every node's start-up)."""
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if not os.path.isdir(os.path.join(here, 'config')):
        from ament_index_python.packages import get_package_share_directory
        here = get_package_share_directory('hapticsub_ros')
    return os.path.join(here, 'config', 'fastdds', f'{name}.xml')


def configure(environ=None):
    """Apply the package's transport to `environ` (default os.environ) unless the user chose
    one; returns one line saying what was done (also left in environ[APPLIED]). Idempotent:
    a second call, or a child process that inherited the result, changes nothing more."""
    env = os.environ if environ is None else environ
    if APPLIED in env:
        return env[APPLIED]
    choice = env.get(CHOICE, 'udp').strip().lower() or 'udp'
    if choice not in CHOICES:
        raise SystemExit(f'{CHOICE}={env[CHOICE]!r}: expected one of {", ".join(CHOICES)}')
    before = {k: env.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                       'FASTRTPS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_BUILTIN_TRANSPORTS')}
    said = _choose(env, choice)
    env[APPLIED] = said
    env[SAVED] = json.dumps(before)
    return said


def undo(environ):
    """`environ` as it was before configure() (a copy): for a process that must start with
    another choice than the one this process inherited (benchmarks, tests)."""
    env = dict(environ)
    for key, value in json.loads(env.pop(SAVED, '{}')).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    env.pop(APPLIED, None)
    return env


def _choose(env, choice):
    rmw = env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if choice == 'fastdds':
        return f'DDS transport: Fast DDS default ({CHOICE}=fastdds)'
    if not rmw.startswith('rmw_fastrtps'):
        return f'DDS transport: left to {rmw}'
    own = [k for k in USER_SETTINGS if env.get(k)]
    if os.path.exists(CWD_PROFILE):
        own.append(os.path.abspath(CWD_PROFILE))
    if own:
        return f'DDS transport: the user\'s ({", ".join(own)})'
    reach = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    if reach == 'OFF':
        return 'DDS transport: unchanged (discovery off)'
    if reach == 'LOCALHOST':
        name = 'localhost_udp_static_peers' if env.get('ROS_STATIC_PEERS', '').strip() \
            else 'localhost_udp'
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile_path(name)
        return f'DDS transport: UDPv4 on localhost ({name}.xml), no shared memory'
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile_path('udp')
    return 'DDS transport: UDPv4 (udp.xml), no shared memory'
