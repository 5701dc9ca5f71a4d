"""hapticsub: the command-line tool: offline work on files (replay, make-session, report,
bench) and the commands that start nodes (demo, bringup, calibrate, record)."""
import argparse
import sys

from hapticsub_ros import __version__


def build_parser():
    """Return the argument parser with one sub-parser per subcommand."""
    parser = argparse.ArgumentParser(
        prog='hapticsub', description='Tools of hapticsub_ros: offline work on files, and '
        'the commands that start its nodes.')
    parser.add_argument('--version', action='version', version=f'hapticsub {__version__}')
    parser.add_argument('--debug', action='store_true',
                        help="show the full traceback of the package's own errors too")
    sub = parser.add_subparsers(dest='command', required=True)
    _live_commands(sub)
    _offline_commands(sub)
    return parser


def _live_commands(sub):
    """demo, bringup, calibrate, record: the commands that start nodes or talk DDS."""
    from hapticsub_ros.devices.backends import KINDS
    demo = sub.add_parser('demo', help='run the main job on the embedded default scene')
    demo.add_argument('--out', default='out/demo', help='folder for the summary and figures')
    demo.add_argument('--scene', default='flat_patch', help='scene name or file')
    demo.add_argument('--tissue', default='', help="tissue name or file ('' = the scene's)")
    demo.set_defaults(func=_demo)

    up = sub.add_parser('bringup', help='start simulation and device_driver as processes '
                        '(calibrating first when the table is missing); Ctrl-C stops all')
    up.add_argument('--scene', default='flat_patch', help='scene name or file')
    up.add_argument('--tissue', default='', help="tissue name or file ('' = the scene's)")
    up.add_argument('--backend', default='scripted', choices=KINDS)
    up.add_argument('--bag-path', default='', help='bag to replay with --backend bag')
    up.add_argument('--namespace', default='', help='ROS namespace of the pair (/left ...)')
    up.add_argument('--params-file', default='',
                    help='a ROS parameter file for the simulation (a tissue file: its tissue)')
    up.add_argument('--instruments', nargs='+', default=[], metavar='NAME',
                    help='several instruments on one tissue: one simulation serving them all '
                         'and one device driver per instrument in its namespace (scripted: '
                         'each presses its own place, two element sizes apart)')
    up.add_argument('--device-names', nargs='+', default=[], metavar='NAME',
                    help='with --backend openhaptics: the device of each instrument (of '
                         'the one stylus without --instruments)')
    up.set_defaults(func=_bringup)

    cal = sub.add_parser('calibrate', help='calibrate a tissue on a scene, write its table')
    cal.add_argument('--tissue', default='paper_default', help='tissue name or file')
    cal.add_argument('--scene', default='flat_patch', help='scene name or file')
    cal.add_argument('--output', default='',
                     help='parameter file to write (default: the tissue file itself in a source '
                          'checkout; from an install space $ROS_HOME/hapticsub_ros/tissues/)')
    cal.add_argument('--report', metavar='DIR', default='',
                     help='also write CSV tables, figures 5-11 and shape errors to DIR')
    cal.add_argument('--rings', type=int, nargs='+', default=[1, 2, 3],
                     help='ring counts to tabulate (default 1 2 3)')
    cal.add_argument('--points', type=int, default=50, help='x/L grid points (>= 40)')
    cal.add_argument('--ratio', default='paper',
                     help="K'm/K'h: 'paper' (= Km/Kh), 'shape' (chosen to keep the "
                          'deformation shape) or a number')
    cal.add_argument('--jobs', type=int, default=0,
                     help='processes to use (default: every core available)')
    cal.add_argument('--force', action='store_true',
                     help='recompute the table even when its inputs have not changed')
    cal.add_argument('--tool-radius', nargs='+', default=[], metavar='R',
                     help="also calibrate ball tools of these radii: metres, or multiples of "
                          "the scene's element size L ('0.5L', 'L/3'); the scene's ball tables "
                          'become these')
    cal.set_defaults(func=_calibrate)

    _identify_command(sub)

    rec = sub.add_parser('record', help="record the package's topics from the network "
                         'into a bag until Ctrl-C')
    rec.add_argument('out', help='bag folder to create')
    rec.add_argument('--storage', default='mcap', choices=['mcap', 'sqlite3'])
    rec.add_argument('--namespace', default='')
    rec.add_argument('--seconds', type=float, default=0.0, help='stop after this long')
    rec.set_defaults(func=_record)


def _offline_commands(sub):
    """replay, make-session, bench, report: the commands on files alone."""
    from hapticsub_ros.devices.scripted import TRAJECTORIES
    rep = sub.add_parser('replay', help='replay a session bag through the core and compare '
                         'the wrenches with the recorded ones')
    rep.add_argument('bag', help='rosbag2 folder holding haptic/frame')
    rep.add_argument('--check', action='store_true',
                     help='exit 1 when any force differs by more than the tolerance')
    rep.add_argument('--tolerance', type=float, default=None,
                     help='force tolerance [N] (default 1e-6 of the peak force)')
    rep.set_defaults(func=_replay)

    mk = sub.add_parser('make-session', help='simulate a scripted session offline and write '
                        'it as a regression bag')
    mk.add_argument('out', help='bag folder to create')
    mk.add_argument('--scene', default='flat_patch')
    mk.add_argument('--tissue', default='')
    mk.add_argument('--trajectory', default=None, nargs='+', choices=TRAJECTORIES,
                    help='the scripted trajectory; with --instruments one for each (or one '
                         'for all)')
    mk.add_argument('--instruments', nargs='+', default=[], metavar='NAME',
                    help='several instruments on one tissue, instrument k pressing the rest '
                         "node nearest to 2 k element sizes along x from the scene's "
                         'contact node (a two-hand session: recording/hands.py)')
    mk.add_argument('--depth', type=float, default=None, help='[m]')
    mk.add_argument('--ramp-s', type=float, default=None,
                    help="[s] (default: the scene's device.ramp_s, else 1.0)")
    mk.add_argument('--hold-s', type=float, default=None,
                    help="[s] (default: the scene's device.hold_s, else 1.0)")
    mk.add_argument('--sweep-length', type=float, default=None,
                    help='[m] (default: 4 depth + 0.04, at most 0.1, as the device driver)')
    mk.add_argument('--frequency-hz', type=float, default=None, help='poke (default 1.0)')
    mk.add_argument('--cycles', type=int, default=None, help='poke (default 3)')
    mk.add_argument('--storage', default='mcap', choices=['mcap', 'sqlite3'])
    mk.add_argument('--tool-radius', default=None, metavar='R',
                    help="a ball-tipped tool of this radius: metres, or a multiple of the "
                         "scene's element size L ('0.5L'); default: the scene's tool.radius, "
                         'else 0 (a point)')
    mk.set_defaults(func=_make_session)

    bench = sub.add_parser('bench', help='time the haptic step and subdivision events')
    bench.add_argument('--quick', action='store_true', help='fewer repetitions')
    bench.set_defaults(func=_bench)

    report = sub.add_parser('report', help='summarise a recorded session bag: steps, '
                            'contact, forces, events, step times, energy')
    report.add_argument('bag', help='rosbag2 folder holding haptic/frame')
    report.add_argument('--plot', metavar='PNG', default='',
                        help='also draw force and depth against time')
    report.set_defaults(func=_report)


def _identify_command(sub):
    ident = sub.add_parser('identify', help='fit a tissue to a measured indentation curve, '
                           'calibrate its table, write its file and a report')
    ident.add_argument('--curve', required=True, metavar='CSV',
                       help='columns depth_m,force_n[,time_s] (time with a hold: the '
                            "relaxation is fitted too); '#' lines are comments")
    ident.add_argument('--scene', default='flat_patch', help='scene name or file')
    ident.add_argument('--name', required=True, help="the new tissue's name")
    ident.add_argument('--tool-radius', type=float, default=0.0, metavar='R',
                       help='the indenter was a ball of R [m] (default: a point press)')
    ident.add_argument('--output', default='',
                       help='tissue file to write (default: config/tissues/NAME.yaml of a '
                            'source checkout; from an install space '
                            '$ROS_HOME/hapticsub_ros/tissues/)')
    ident.add_argument('--base-tissue', default='paper_default',
                       help='node mass, damping and Km/Kh are taken from this tissue')
    ident.add_argument('--fit-mesh-stiffening', action='store_true',
                       help='fit the mesh springs\' stiffening too (default: home only)')
    ident.add_argument('--source', default='',
                       help="the curve's source, for the tissue file (default: the CSV's "
                            'comment lines)')
    ident.add_argument('--report', default='', help='report file (default: next to the '
                       'tissue file, .identify.md)')
    ident.add_argument('--rings', type=int, nargs='+', default=[1, 2, 3],
                       help='ring counts to tabulate (default 1 2 3)')
    ident.add_argument('--jobs', type=int, default=0,
                       help='processes for the calibration (default: every core available)')
    ident.set_defaults(func=_identify)


def _identify(args):
    from hapticsub_ros.calibration.identify_job import identify_tissue
    try:
        identify_tissue(args.curve, args.scene, args.name, tool_radius=args.tool_radius,
                        output=args.output, base_tissue=args.base_tissue,
                        fit_mesh=args.fit_mesh_stiffening, rings=tuple(args.rings),
                        jobs=args.jobs or None, report=args.report, source=args.source)
    except KeyboardInterrupt:
        print('hapticsub identify: interrupted', file=sys.stderr)
        return 130
    return 0


def _calibrate(args):
    from hapticsub_ros.calibration.job import calibrate_tissue
    try:
        calibrate_tissue(args.tissue, args.scene, output=args.output, report_dir=args.report,
                         rings=tuple(args.rings), points=args.points, ratio=args.ratio,
                         jobs=args.jobs or None, force=args.force,
                         tool_radii=tuple(args.tool_radius))
    except KeyboardInterrupt:
        print('hapticsub calibrate: interrupted; nothing was written', file=sys.stderr)
        return 130
    return 0


def _bringup(args):
    from hapticsub_ros.tools.bringup import Bringup
    from hapticsub_ros.core.files.config import load_scene
    from hapticsub_ros.tools.demo import ensure_calibrated
    from hapticsub_ros.tools.plan import bringup_plan
    from hapticsub_ros.nodes.params import tissue_from_params_files
    # Refused here (InputError, one line), before anything starts.
    plan = bringup_plan(scene=args.scene, tissue=args.tissue, backend=args.backend,
                        bag_path=args.bag_path, namespace=args.namespace,
                        params_file=args.params_file, instruments=args.instruments,
                        device_names=args.device_names)
    from_file = tissue_from_params_files(['--ros-args', '--params-file', args.params_file]) \
        if args.params_file else ''
    tissue = args.tissue or from_file or load_scene(args.scene).tissue
    bringup = Bringup()
    if ensure_calibrated(bringup, tissue, args.scene) != 0:
        return 1
    try:    # whatever fails from here on, nothing started is left running
        sim = bringup.start_planned(plan[0], watch={'ready': 'ready:'})
        sim.wait_for('ready', 120.0)
        drivers = [bringup.start_planned(entry) for entry in plan[1:]]
        code = bringup.wait(until=drivers if args.backend != 'openhaptics' else None)
    finally:
        codes = bringup.stop_all()
    print(f'[bringup] stopped: {codes}', flush=True)
    bad = {k: v for k, v in codes.items() if v not in (0, None)}
    if bad:
        print(f'hapticsub bringup: exit codes {codes}', file=sys.stderr)
    return code if code not in (0, 130) else (1 if bad else 0)


def _report(args):
    from hapticsub_ros.recording.summary import summarise_bag
    print(summarise_bag(args.bag, plot=args.plot))
    return 0


def _replay(args):
    from hapticsub_ros.recording.session import replay
    r = replay(args.bag, tolerance=args.tolerance)
    print(f"{args.bag}: {r['steps']} steps, max force error {r['max_error']:.3e} N at step "
          f"{r['max_at']} (tolerance {r['tolerance']:.3e} N, peak {r['peak_force']:.4f} N)")
    if r['models']:
        print(f"force models: {r['models']} recorded, max relative difference "
              f"{r['model_max_error']:.3e} (tolerance {r['model_tolerance']:.0e})")
    else:
        print('force models: none recorded (a bag from before the local force model)')
    if r['first_bad'] is not None:
        rec, got = r['first_bad_values']
        print(f"first difference at step {r['first_bad']}: recorded {rec}, replayed {got}")
        return 1 if args.check else 0
    if not r['models_ok']:
        print('the replayed force models differ from the recorded ones')
        return 1 if args.check else 0
    print('replay matches')
    return 0


def _make_session(args):
    from hapticsub_ros.devices.scripted import ScriptedStylus
    from hapticsub_ros.recording.session import make_session
    from hapticsub_ros.tools import plan
    if args.tool_radius is not None:
        from hapticsub_ros.calibration.ball_job import ratio_of
        from hapticsub_ros.core.files.config import load_scene, load_tissue
        scene = load_scene(args.scene)
        size = scene.build_mesh(load_tissue(args.tissue or scene.tissue)).element_size()
        args.tool_radius = ratio_of(args.tool_radius, size) * size
    trajectories = args.trajectory or [None]
    names = args.instruments or ['']
    if len(trajectories) not in (1, len(names)):
        raise SystemExit(f'hapticsub make-session: {len(trajectories)} trajectories for '
                         f'{len(names)} instruments (give one, or one each)')
    styluses = {name: ScriptedStylus.for_scene(
        args.scene, trajectory=trajectories[k % len(trajectories)], depth=args.depth,
        ramp_s=args.ramp_s, hold_s=args.hold_s, sweep_length=args.sweep_length,
        frequency_hz=args.frequency_hz, cycles=args.cycles, tool_radius=args.tool_radius,
        press_at=plan.press_place(args.scene, k) if k else None)
        for k, name in enumerate(names)}
    if args.instruments:
        from hapticsub_ros.core.files.config import load_scene, load_tissue
        from hapticsub_ros.core.sim.instruments import check_instruments
        from hapticsub_ros.recording.session import make_hands_session
        check_instruments(names)
        scene = load_scene(args.scene)
        steps = make_hands_session(args.out, scene, load_tissue(args.tissue or scene.tissue),
                                   styluses, storage=args.storage,
                                   tool_radius=args.tool_radius)
    else:
        steps = make_session(args.out, args.scene, styluses[''], tissue_name=args.tissue,
                             storage=args.storage, tool_radius=args.tool_radius)
    print(f'wrote {args.out}: {steps} haptic steps')
    return 0


def _record(args):
    import signal
    import threading
    import time as _time
    from hapticsub_ros.nodes.recorder import Recorder
    recorder = Recorder(args.out, storage=args.storage, namespace=args.namespace)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    start = _time.monotonic()
    while not stop.wait(0.1):
        if args.seconds and _time.monotonic() - start > args.seconds:
            break
    counts = recorder.close()
    print(f'wrote {args.out}: ' + ', '.join(f'{t}: {n}' for t, n in counts.items()))
    return 0


def _demo(args):
    from hapticsub_ros.tools.demo import run_demo
    return run_demo(args)


def _bench(args):
    from hapticsub_ros.tools.demo import run_bench
    return run_bench(args)


def main(argv=None):
    """Entry point of the `hapticsub` console script.

    The package's own errors (`core.errors.HapticsubError`: a bad file, a solve that did
    not converge, an unreadable bag) are one line and exit 2; `--debug` shows their
    traceback. Anything else is a bug and keeps its traceback.
    """
    from hapticsub_ros.core.errors import HapticsubError
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except HapticsubError as exc:
        if args.debug:
            raise
        print(f'hapticsub {args.command}: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
