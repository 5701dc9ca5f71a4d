"""hapticsub: the offline command-line tool (no DDS needed)."""
import argparse
import sys

from hapticsub_ros import __version__


def _not_yet(name, issue):
    def handler(_args):
        print(f'hapticsub {name}: not available in this build yet (tracked as issue {issue})',
              file=sys.stderr)
        return 3
    return handler


def build_parser():
    """Return the argument parser with one sub-parser per subcommand."""
    parser = argparse.ArgumentParser(
        prog='hapticsub', description='Offline tools of hapticsub_ros (no ROS graph needed).')
    parser.add_argument('--version', action='version', version=f'hapticsub {__version__}')
    sub = parser.add_subparsers(dest='command', required=True)

    demo = sub.add_parser('demo', help='run the main job on the embedded default scene')
    demo.add_argument('--out', default='out/demo', help='folder for the summary and figures')
    demo.add_argument('--scene', default='flat_patch', help='scene name or file')
    demo.add_argument('--tissue', default='', help="tissue name or file ('' = the scene's)")
    demo.set_defaults(func=_demo)

    cal = sub.add_parser('calibrate', help='calibrate a tissue on a scene, write its table')
    cal.add_argument('--tissue', default='paper_default', help='tissue name or file')
    cal.add_argument('--scene', default='flat_patch', help='scene name or file')
    cal.add_argument('--output', default='',
                     help='parameter file to write (default: the tissue file itself)')
    cal.add_argument('--report', metavar='DIR', default='',
                     help='also write CSV tables, figures 5-11 and shape errors to DIR')
    cal.add_argument('--rings', type=int, nargs='+', default=[1, 2, 3],
                     help='ring counts to tabulate (default 1 2 3)')
    cal.add_argument('--points', type=int, default=50, help='x/L grid points (>= 40)')
    cal.add_argument('--ratio', default='paper',
                     help="K'm/K'h: 'paper' (= Km/Kh), 'shape' (chosen to keep the "
                          'deformation shape) or a number')
    cal.set_defaults(func=_calibrate)

    rep = sub.add_parser('replay', help='replay a bag through the core and compare wrenches')
    rep.add_argument('bag', help='rosbag2 folder')
    rep.add_argument('--check', action='store_true', help='exit non-zero on a mismatch')
    rep.set_defaults(func=_not_yet('replay', 6))

    bench = sub.add_parser('bench', help='time the haptic step and subdivision events')
    bench.add_argument('--quick', action='store_true', help='fewer repetitions')
    bench.set_defaults(func=_bench)

    report = sub.add_parser('report', help='summarise a recorded session')
    report.add_argument('bag', help='rosbag2 folder')
    report.set_defaults(func=_not_yet('report', 7))
    return parser


def _calibrate(args):
    from hapticsub_ros.calibration_job import CalibrationError, calibrate_tissue
    from hapticsub_ros.core.config import ConfigError
    from hapticsub_ros.core.mesh import MeshError
    try:
        calibrate_tissue(args.tissue, args.scene, output=args.output, report_dir=args.report,
                         rings=tuple(args.rings), points=args.points, ratio=args.ratio)
    except (ConfigError, MeshError, CalibrationError) as exc:
        print(f'hapticsub calibrate: {exc}', file=sys.stderr)
        return 2
    return 0


def _demo(args):
    from hapticsub_ros.demo import run_demo
    return run_demo(args)


def _bench(args):
    from hapticsub_ros.demo import run_bench
    return run_bench(args)


def main(argv=None):
    """Entry point of the `hapticsub` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
