"""A text summary of a session bag (`hapticsub report`), hand by hand for a two-hand bag,
and its figure of force and depth against time."""
import numpy as np

from hapticsub_ros.core.files.atomic_files import write_figure
from hapticsub_ros.recording.bags import BagError, bag_info, read_frames, read_topic
from hapticsub_ros.recording.hands import prefix_of
from hapticsub_ros.recording.metadata import SCENE_NAME, TISSUE_NAME, label, settings_of


def summarise_bag(path, *, plot=''):
    """A text summary of a session bag (and optionally a PNG of force and depth); a
    two-hand bag's, hand by hand."""
    topics, custom = bag_info(path)
    names = settings_of(path, custom).get('instruments') or ['']
    lines = [f'{path}: scene {label(custom, SCENE_NAME)}, tissue {label(custom, TISSUE_NAME)}']
    curves = []
    for name in names:
        prefix = prefix_of(name)
        frames = read_frames(path, prefix + 'haptic/frame') \
            if prefix + 'haptic/frame' in topics else {'stamp_ns': []}
        if len(frames['stamp_ns']) == 0:
            raise BagError(f'{path}: holds no {prefix}haptic/frame messages')
        events = [m.event for _, m in read_topic(path, prefix + 'haptic/event')] \
            if prefix + 'haptic/event' in topics else []
        if name:
            lines.append(f'  instrument {name}:')
        lines += _summary_lines(frames, events)
        curves.append((name, frames))
    lines.append('  topics: ' + ', '.join(f'{k} ({c})' for k, (_ty, c) in
                                         sorted(topics.items())))
    if plot:
        _plot(curves, plot)
        lines.append(f'  plot: {plot}')
    return '\n'.join(lines)


def _summary_lines(frames, events):
    """`summarise_bag`'s lines of one instrument's frames and events."""
    n = len(frames['stamp_ns'])
    t = (frames['stamp_ns'] - frames['stamp_ns'][0]) * 1e-9
    force = np.linalg.norm(frames['force'], axis=1)
    contact = frames['contact'] >= 0
    step = frames['step_us']
    return [f'  {n} haptic steps over {t[-1]:.3f} s ({(n - 1) / t[-1]:.0f} Hz)'
            if t[-1] > 0 else f'  {n} haptic steps',
            f'  in contact {contact.mean() * 100:.1f}% of steps, contact nodes '
            f'{sorted(set(frames["contact"][contact].tolist()))[:12]}',
            f'  peak force {force.max():.4f} N at {t[np.argmax(force)]:.3f} s, peak depth '
            f'{frames["depth"].max() * 1e3:.2f} mm',
            f"  K'h {frames['kh_area'][contact].min() if contact.any() else 0:.3f}.."
            f"{frames['kh_area'].max():.3f} N/m, K'm {frames['km_area'].min():.3f}.."
            f"{frames['km_area'].max():.3f} N/m",
            f'  step time p50 {np.percentile(step, 50):.1f} us, p99 '
            f'{np.percentile(step, 99):.1f} us, max {step.max():.1f} us',
            f'  energy max {frames["energy"].max():.3e} J',
            f'  events ({len(events)}): ' + ', '.join(
                f'{e} x{events.count(e)}' for e in dict.fromkeys(events))]


def _plot(curves, path):
    """Force and depth against time of each instrument's frames, into PNG `path`."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for name, frames in curves:
        t = (frames['stamp_ns'] - frames['stamp_ns'][0]) * 1e-9
        a.plot(t, np.linalg.norm(frames['force'], axis=1), label=name or None)
        b.plot(t, frames['depth'] * 1e3)
    a.set(ylabel='force [N]')
    if len(curves) > 1:
        a.legend()
    b.set(xlabel='time [s]', ylabel='depth [mm]')
    fig.tight_layout()
    try:
        write_figure(path, fig, dpi=110)
    finally:
        plt.close(fig)
