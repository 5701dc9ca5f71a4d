"""The main job (`hapticsub demo`) and the quick benchmark (`hapticsub bench`).

The demo runs the default scene end to end on this machine with the scripted stylus: it
calibrates the tissue if its table is missing, brings the simulation and the device driver
up as separate processes, records the session as a bag, and summarises rates, round-trip
latency, force against depth (compared with the coarse target), subdivision events, and
draws the deformed mesh and the force curve.
"""
import json
import os
import random
import shutil
import sys
import time

import numpy as np

from hapticsub_ros.core.files.atomic_files import write_figure, write_text

def environment():
    """Keep the demo on this machine and off any lab domain unless told otherwise."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(random.randint(1, 101))
    return os.environ['ROS_DOMAIN_ID']


def ensure_calibrated(bringup, tissue_name, scene_name, log=print):
    """Run the calibration node when the tissue has no table for the scene."""
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.files.lut import LookupTable, StaleTable
    tissue, scene = load_tissue(tissue_name), load_scene(scene_name)
    if scene.name in tissue.lut and scene.rings in tissue.lut[scene.name].kh_scale:
        try:
            LookupTable.for_scene(tissue, scene.name).check_inputs(scene.build_mesh(tissue),
                                                                   tissue, scene)
            return 0
        except StaleTable as exc:
            log(f'[demo] {exc}: calibrating')
    else:
        log(f'[demo] {tissue.name} has no table for {scene.name}: calibrating')
    return bringup.run_once('calibration', {'tissue': tissue_name, 'scene': scene_name})


def run_demo(args):
    """`hapticsub demo`: see the module docstring. Returns the exit code."""
    from hapticsub_ros.tools.bringup import Bringup
    from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue

    t_start = time.monotonic()
    domain = environment()
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    bag_path = os.path.join(out, 'session')
    shutil.rmtree(bag_path, ignore_errors=True)
    tissue_label = args.tissue or "the scene's"
    print(f'[demo] scene {args.scene}, tissue {tissue_label}, ROS_DOMAIN_ID={domain}, '
          f'output {out}', flush=True)
    try:
        scene = load_scene(args.scene)
        tissue_name = args.tissue or scene.tissue
        load_tissue(tissue_name)
    except ConfigError as exc:
        print(f'hapticsub demo: {exc}', file=sys.stderr)
        return 2
    bringup = Bringup()
    if ensure_calibrated(bringup, tissue_name, args.scene) != 0:
        print('hapticsub demo: calibration failed', file=sys.stderr)
        return 1
    from hapticsub_ros.nodes.recorder import Recorder
    recorder = Recorder(bag_path)
    sim_stats, drv_stats = os.path.join(out, 'simulation.json'), os.path.join(out, 'driver.json')
    code = 1
    try:
        sim = bringup.start('simulation', {'scene': args.scene, 'tissue': tissue_name,
                                           'stats_file': sim_stats},
                            watch={'ready': 'ready:'})
        if not sim.wait_for('ready', 120.0):
            print('hapticsub demo: the simulation did not become ready', file=sys.stderr)
            return 1
        # The driver holds its script until the simulation and this recorder are matched.
        driver = bringup.start('device_driver', {'scene': args.scene, 'wait_subscribers': 2,
                                                 'stats_file': drv_stats})
        code = bringup.wait(until=driver, timeout_s=120.0)
    finally:
        codes = bringup.stop_all()
        counts = recorder.close()
    if code != 0 or any(c not in (0, None) for c in codes.values()):
        print(f'hapticsub demo: a node failed ({codes})', file=sys.stderr)
        return code or 1
    summary = summarise(out, bag_path, sim_stats, drv_stats, scene, tissue_name, counts,
                        time.monotonic() - t_start)
    print(summary, flush=True)
    return 0


def summarise(out, bag_path, sim_stats, drv_stats, scene, tissue_name, counts, elapsed):
    """Write summary.md, force.png and mesh.png; return the summary text."""
    from hapticsub_ros.recording.bags import read_topic
    from hapticsub_ros.core.statics.lut_calibration import Calibrator
    from hapticsub_ros.core.files.config import load_tissue
    from hapticsub_ros.devices.scripted import ScriptedStylus

    with open(sim_stats) as fh:
        sim = json.load(fh)
    with open(drv_stats) as fh:
        drv = json.load(fh)
    poses = read_topic(bag_path, 'stylus/pose')
    wrenches = read_topic(bag_path, 'tissue/wrench')
    stylus = ScriptedStylus.for_scene(scene)     # where the driver's stylus pressed
    point, normal = stylus.point, stylus.normal
    pose_by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _, m in poses}
    depth, force = [], []
    for _, w in wrenches:
        p = pose_by_stamp.get((w.header.stamp.sec, w.header.stamp.nanosec))
        if p is None:
            continue
        tip = np.array([p.pose.position.x, p.pose.position.y, p.pose.position.z])
        depth.append(float((point - tip) @ normal))
        force.append(float(np.array([w.wrench.force.x, w.wrench.force.y,
                                     w.wrench.force.z]) @ normal))
    depth, force = np.array(depth), np.array(force)
    tissue = load_tissue(tissue_name)
    cal = Calibrator(scene.build_mesh(tissue), scene.contact_node)
    pressed = depth > 0.02 * cal.element_size
    grid = np.linspace(0.02, max(0.03, depth.max() / cal.element_size if len(depth) else 1), 25)
    target = cal.coarse_force(grid)
    expected = np.interp(depth[pressed] / cal.element_size, grid, target)
    deviation = (force[pressed] - expected) / expected if pressed.any() else np.array([np.nan])
    lat = np.array(drv['round_trip_us'])
    t_log = np.array([t for t, _ in poses]) * 1e-9
    duration = t_log[-1] - t_log[0] if len(t_log) > 1 else float('nan')
    lines = [
        f'# hapticsub demo: {scene.name}, tissue {tissue.name}', '',
        f'- wall time {elapsed:.1f} s; bag `{os.path.relpath(bag_path, out)}` '
        f'({", ".join(f"{k}: {n}" for k, n in counts.items())})',
        f'- pose rate {len(poses) / duration:.0f} Hz, wrench rate '
        f'{len(wrenches) / duration:.0f} Hz (recorded, {duration:.2f} s); the driver sent '
        f'{drv["poses"]} poses and received {drv["wrenches"]} wrenches',
        f'- pose-to-wrench round trip (driver, two processes over DDS): p50 '
        f'{np.percentile(lat, 50):.0f} us, p99 {np.percentile(lat, 99):.0f} us, max '
        f'{lat.max():.0f} us ({len(lat)} samples)',
        f'- simulation step: p50 {sim["step_p50_us"]:.1f} us, p99 {sim["step_p99_us"]:.1f} '
        f'us, missed 1 ms deadlines {sim["missed_deadlines"]}, dropped inputs '
        f'{sim["dropped_inputs"]}',
        f'- subdivision events: {sim["subdivisions"]} subdivide, {sim["coarsenings"]} '
        f'coarsen ({", ".join(e[1] for e in sim["events"])})',
        f'- force against the coarse static target Fc(x) while pressed: max deviation '
        f'{np.nanmax(np.abs(deviation)) * 100:.2f}% (median {np.nanmedian(np.abs(deviation)) * 100:.2f}%), '
        f'peak depth {depth.max() * 1e3:.1f} mm (x/L = {depth.max() / cal.element_size:.2f}), '
        f'peak force {force.max():.3f} N',
        '- figures: `force.png` (force against depth, with Fc), `mesh.png` (deformed mesh at '
        'the deepest point, subdivided area coloured)']
    text = '\n'.join(lines) + '\n'
    write_text(os.path.join(out, 'summary.md'), text)
    _plots(out, bag_path, depth, force, grid * cal.element_size, target)
    return text


def _plots(out, bag_path, depth, force, target_depth, target):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from hapticsub_ros.recording.bags import BagError, read_topic

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(depth * 1e3, force, '.', ms=2, label='simulation (teleoperated press)')
    ax.plot(target_depth * 1e3, target, 'k-', label='coarse static target Fc(x)')
    ax.set(xlabel='depth [mm]', ylabel='force along the normal [N]')
    ax.legend()
    fig.tight_layout()
    write_figure(os.path.join(out, 'force.png'), fig, dpi=110)
    plt.close(fig)
    try:
        meshes = read_topic(bag_path, 'tissue/mesh')
    except BagError:
        meshes = []
    if not meshes:
        return
    marker = min((m for _, m in meshes), key=lambda m: min(p.z for p in m.points))
    pts = np.array([[p.x, p.y, p.z] for p in marker.points]).reshape(-1, 3, 3)
    cols = np.array([[c.r, c.g, c.b, c.a] for c in marker.colors]).reshape(-1, 3, 4)[:, 0]
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection='3d')
    ax.add_collection3d(Poly3DCollection(pts * 1e3, facecolors=cols, edgecolors='k',
                                         linewidths=0.2))
    lo, hi = pts.reshape(-1, 3).min(axis=0) * 1e3, pts.reshape(-1, 3).max(axis=0) * 1e3
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], max(hi[2], lo[2] + 1)),
           xlabel='x [mm]', ylabel='y [mm]', zlabel='z [mm]',
           title='deformed mesh at the deepest point (orange: subdivided area; '
                 'z stretched)')
    span = hi - lo
    ax.set_box_aspect((span[0], span[1], max(span[0], span[1]) * 0.35))
    ax.view_init(elev=25, azim=-60)
    fig.tight_layout()
    write_figure(os.path.join(out, 'mesh.png'), fig, dpi=110)
    plt.close(fig)


def run_bench(args):
    """`hapticsub bench`: the core benchmark table (see benchmarks/bench_core.py)."""
    import runpy
    from hapticsub_ros.core.files.config import package_root
    # benchmarks/ sits at the workspace's root, beside the package's folder.
    script = os.path.join(os.path.dirname(package_root()), 'benchmarks', 'bench_core.py')
    if not os.path.isfile(script):
        print('hapticsub bench: benchmarks/ is not installed with the package; run it from '
              'a checkout', file=sys.stderr)
        return 2
    sys.argv = [script] + (['--quick'] if args.quick else [])
    runpy.run_path(script, run_name='__main__')
    return 0
