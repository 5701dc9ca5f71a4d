"""Measured indentation curves: the CSV `hapticsub identify` fits a tissue to.

Columns (a header line naming them, in any order): `depth_m` (the indenter's depth below
the rest surface [m]) and `force_n` (the force on it [N]), with an optional `time_s` [s].
Lines starting with '#' are comments (a curve's source, say). Without `time_s` the curve is
a slow press: depth strictly increasing. With `time_s` the press is as the data were taken,
time strictly increasing, and the depth may stay (a hold, whose relaxation is fitted) but
never falls (unloading is not fitted). Every value finite and >= 0; at least MIN_POINTS
points. An error names the file, the line and the reason.
"""
import csv
from dataclasses import dataclass
import math

import numpy as np

from hapticsub_ros.core.files.atomic_files import write_text
from hapticsub_ros.core.errors import InputError

COLUMNS = ('depth_m', 'force_n', 'time_s')
REQUIRED = ('depth_m', 'force_n')
MIN_POINTS = 5
# A hold is at least this many points at the deepest depth (to within HOLD_RTOL of it).
HOLD_POINTS = 3
HOLD_RTOL = 1e-9


class CurveError(InputError):
    """A curve file that cannot be fitted; the message names the file and the line."""


@dataclass
class Curve:
    """An indentation curve: depth [m], force [N], time [s] or None."""

    depth: np.ndarray
    force: np.ndarray
    time: np.ndarray = None
    path: str = ''
    comments: tuple = ()     # the file's '#' lines, without the '#'

    @property
    def hold(self):
        """The indices of the hold at the deepest depth (a timed curve's last points at its
        deepest depth, at least HOLD_POINTS of them), or an empty array."""
        if self.time is None:
            return np.zeros(0, dtype=np.int64)
        deep = self.depth >= self.depth.max() * (1.0 - HOLD_RTOL)
        first = int(np.argmax(deep))
        held = np.arange(first, len(self.depth))
        return held if len(held) >= HOLD_POINTS and deep[first:].all() else \
            np.zeros(0, dtype=np.int64)

    @property
    def peak(self):
        """The largest force [N]."""
        return float(self.force.max())


def _number(path, line, name, text):
    try:
        value = float(text)
    except ValueError:
        raise CurveError(f'{path}:{line}: {name} is not a number: {text.strip()!r}') from None
    if not math.isfinite(value):
        raise CurveError(f'{path}:{line}: {name} is not finite: {text.strip()!r}')
    if value < 0.0:
        raise CurveError(f'{path}:{line}: {name} is negative: {value:g}')
    return value


def _header(path, rows):
    """(line number, column names) of the first line that is not a comment."""
    for line, row in rows:
        if row and not row[0].lstrip().startswith('#'):
            names = [c.strip() for c in row]
            unknown = [c for c in names if c not in COLUMNS]
            if unknown:
                raise CurveError(f'{path}:{line}: unknown column {unknown[0]!r} (columns: '
                                 f'{", ".join(COLUMNS)}; time_s optional)')
            missing = [c for c in REQUIRED if c not in names]
            if missing:
                raise CurveError(f'{path}:{line}: missing column {missing[0]} (the header '
                                 f'names {", ".join(names) or "nothing"})')
            if len(set(names)) != len(names):
                raise CurveError(f'{path}:{line}: a column is named twice: {", ".join(names)}')
            return line, names
    raise CurveError(f'{path}: no header line (columns depth_m,force_n[,time_s])')


def read_curve(path):
    """The `Curve` of a CSV file (see the module docstring); CurveError where it is not
    one."""
    try:
        with open(path, encoding='utf-8-sig', newline='') as fh:   # a BOM (Excel) too
            rows = list(enumerate(csv.reader(fh), start=1))
    except OSError as exc:
        raise CurveError(f'{path}: cannot read: {exc.strerror}') from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise CurveError(f'{path}: not a CSV text file: {exc}') from None
    head, names = _header(path, rows)
    values, lines = {c: [] for c in names}, []
    for line, row in rows:
        if line <= head or not row or row[0].lstrip().startswith('#') or \
                not any(c.strip() for c in row):
            continue
        if len(row) != len(names):
            raise CurveError(f'{path}:{line}: {len(row)} values, the header names '
                             f'{len(names)} ({", ".join(names)})')
        for name, text in zip(names, row):
            values[name].append(_number(path, line, name, text))
        lines.append(line)
    if len(lines) < MIN_POINTS:
        raise CurveError(f'{path}:{lines[-1] if lines else head}: {len(lines)} data points, '
                         f'at least {MIN_POINTS} are needed')
    comments = tuple(row[0].lstrip()[1:].strip() + ''.join(f',{c}' for c in row[1:])
                     for _line, row in rows if row and row[0].lstrip().startswith('#'))
    curve = Curve(np.array(values['depth_m']), np.array(values['force_n']),
                  np.array(values['time_s']) if 'time_s' in values else None, str(path),
                  comments)
    _check_order(curve, lines)
    return curve


def _check_order(curve, lines):
    """Depth strictly increasing without time; with time, time strictly increasing and
    depth never falling."""
    path = curve.path
    if curve.time is not None:
        bad = np.flatnonzero(np.diff(curve.time) <= 0.0)
        if len(bad):
            k = bad[0] + 1
            raise CurveError(f'{path}:{lines[k]}: time_s does not increase '
                             f'({curve.time[k]:g} after {curve.time[k - 1]:g})')
        bad = np.flatnonzero(np.diff(curve.depth) < 0.0)
        why = 'falls (unloading is not fitted: give the press and its hold)'
    else:
        bad = np.flatnonzero(np.diff(curve.depth) <= 0.0)
        why = 'does not increase (without time_s the curve is a press; a hold needs time_s)'
    if len(bad):
        k = bad[0] + 1
        raise CurveError(f'{path}:{lines[k]}: depth_m {why}: {curve.depth[k]:g} after '
                         f'{curve.depth[k - 1]:g}')
    if not curve.depth.max() > 0.0:
        raise CurveError(f'{path}:{lines[-1]}: every depth is 0: nothing is pressed')
    if not curve.force.max() > 0.0:
        raise CurveError(f'{path}:{lines[-1]}: every force is 0: nothing to fit')


def write_curve(path, curve, comments=()):
    """Write `curve` as a CSV that `read_curve` reads back, `comments` as '#' lines first."""
    timed = curve.time is not None
    lines = [f'# {text}' for text in comments]
    lines.append('time_s,depth_m,force_n' if timed else 'depth_m,force_n')
    for k in range(len(curve.depth)):
        lead = f'{curve.time[k]:.6g},' if timed else ''
        lines.append(f'{lead}{curve.depth[k]:.9g},{curve.force[k]:.9g}')
    return write_text(path, '\n'.join(lines) + '\n')
