"""The calibration's work as independent tasks, spread over the machine's cores.

A task is a pure function of the coarse mesh and its own arguments: it builds its own
Calibrator, so its result does not depend on which process ran it, nor on what ran before
it. The tables are therefore the same with one process or several (test_calibration.py).

The main process and `jobs - 1` helper processes (started with 'spawn': the calibration
node holds DDS threads, which a fork must not copy) take tasks off one queue, the largest
first. Helpers ignore SIGINT: on Ctrl-C the main process ends them (`Work.close`) and the
job writes nothing.
"""
import multiprocessing
import os
import queue
import signal
import traceback
from dataclasses import dataclass

import numpy as np

from hapticsub_ros.core.statics.lut_calibration import Calibrator, NoSolution, SolveError, \
    check_forces
from hapticsub_ros.core.statics.statics import StaticsError


def available_cores():
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # not Linux
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Task:
    """One unit of calibration work.

    kind 'table': the fixed-ratio table of `node` (args: grid, rings, q[, a ball's radius [m]]);
    'factors': the raw K'h / Kh of `node` on the node grid (args: rings, grid, q), None where
    a depth has no solution; 'check': the largest force error of a finished table used at
    `node` (args: points {rings: [(x / L, K'h / Kh, K'm / Km)]}, grid).
    `solves` is the press solves it takes (the progress's unit), `label` what it is.
    """

    kind: str
    node: int
    args: tuple
    solves: float
    label: str


def run_task(coarse, task, advance=None):
    """The result of `task` on the mesh `coarse`; `advance(solves, where)` is called as it
    goes."""
    advance = advance or (lambda *_: None)
    if task.kind == 'table':     # args (grid, rings, q[, a ball's radius [m]])
        grid, rings, q, *radius = task.args
        cal = Calibrator(coarse, task.node, tool_radius=radius[0] if radius else 0.0)
        return cal.run(grid, rings=rings, ratios=[q], progress=lambda k, x: advance(
            1.0, f'{task.label}, ' + (f'{k} rings' if k else 'coarse press') + f', x/L {x:.2f}'))
    if task.kind == 'factors':
        rings, grid, q = task.args
        cal = Calibrator(coarse, task.node)
        row = []
        forces = cal.coarse_force(grid)
        advance(len(grid), f'{task.label}, coarse press')
        for x, f in zip(grid, forces):
            try:
                row.append(cal.solve_fixed_ratio(rings, x * cal.element_size, f, q,
                                                 guess=row[-1] if row else 1.0))
            except NoSolution:
                return None
            except StaticsError as exc:
                raise SolveError(f'{rings} rings, node factor of node {task.node}, x/L = '
                                 f'{x:g}: {exc}') from None
            advance(1.0, f'{task.label}, {rings} rings, x/L {x:.2f}')
        return np.array(row)
    if task.kind == 'check':
        points, grid = task.args
        cal = Calibrator(coarse, task.node)
        fc = cal.coarse_force(grid)
        advance(len(grid), f'{task.label}, coarse press')
        out = {}
        for k, pts in points.items():
            try:
                forces = check_forces(cal, k, pts)
            except StaticsError as exc:
                raise SolveError(f'{k} rings, table check at node {task.node}: {exc}') \
                    from None
            out[k] = max(abs(f / c - 1.0) for f, c in zip(forces, fc))
            advance(len(pts), f'{task.label}, {k} rings')
        return out
    raise ValueError(f'unknown task kind {task.kind!r}')


def _serve(coarse, tasks, results):
    """A helper process: run tasks off `tasks` until None, answer on `results` with
    ('progress', solves, where), ('done', index, result) or ('error', index, exception)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        item = tasks.get()
        if item is None:
            return
        index, task = item
        try:
            out = run_task(coarse, task, lambda n, where: results.put(('progress', n, where)))
        except Exception as exc:   # noqa: BLE001 - handed to the main process, raised there
            try:
                results.put(('error', index, exc))
            except Exception:      # noqa: BLE001 - an exception that does not pickle
                results.put(('error', index, RuntimeError(traceback.format_exc())))
        else:
            results.put(('done', index, out))


class Work:
    """The main process and its helpers, for one mesh. Use as a context manager.

    Parameters
    ----------
    coarse : Mesh
    jobs : int or None
        Processes in all (default: the cores available, at most MAX_JOBS).
    progress : progress.Progress or None
    """

    MAX_JOBS = 8

    def __init__(self, coarse, jobs=None, progress=None):
        self.coarse = coarse
        self.jobs = max(1, min(int(jobs or available_cores()), self.MAX_JOBS))
        self.progress = progress
        self._helpers = []
        self._tasks = self._results = None

    def __enter__(self):
        if self.jobs > 1:
            ctx = multiprocessing.get_context('spawn')
            self._tasks, self._results = ctx.Queue(), ctx.Queue()
            for _ in range(self.jobs - 1):
                helper = ctx.Process(target=_serve, args=(self.coarse, self._tasks,
                                                          self._results), daemon=True)
                helper.start()
                self._helpers.append(helper)
        return self

    def __exit__(self, kind, value, tb):
        self.close(clean=kind is None)
        return False

    def close(self, clean=True):
        """End the helpers: asked to finish when `clean`, else terminated at once."""
        for helper in self._helpers:
            if clean and helper.is_alive():
                self._tasks.put(None)
        for helper in self._helpers:
            helper.join(timeout=5.0 if clean else 0.0)
            if helper.is_alive():
                helper.terminate()
                helper.join(timeout=5.0)
        self._helpers = []

    def _advance(self, solves, where):
        if self.progress is not None:
            self.progress.advance(solves, where)

    def run(self, tasks, *, plan=True):
        """The results of `tasks`, in their order (each task's exception is raised here);
        their solves are added to the progress's plan unless `plan` is False."""
        if self.progress is not None and plan:
            self.progress.plan(sum(t.solves for t in tasks))
        if not self._helpers:
            return [run_task(self.coarse, t, self._advance) for t in tasks]
        order = sorted(range(len(tasks)), key=lambda i: -tasks[i].solves)
        for i in order:
            self._tasks.put((i, tasks[i]))
        results = {}
        while len(results) < len(tasks):
            self._collect(results, block=False)
            try:
                index, task = self._tasks.get(timeout=0.01)
            except queue.Empty:
                if len(results) < len(tasks):
                    self._collect(results, block=True)
                continue
            if task is None:          # (never queued by run; kept for the helpers)
                continue
            results[index] = run_task(self.coarse, task, self._advance)
        return [results[i] for i in range(len(tasks))]

    def _collect(self, results, *, block):
        """Take the helpers' messages: progress, results; raise a task's exception."""
        while True:
            try:
                kind, a, b = self._results.get(timeout=0.05) if block else \
                    self._results.get_nowait()
            except queue.Empty:
                return
            block = False
            if kind == 'progress':
                self._advance(a, b)
            elif kind == 'done':
                results[a] = b
            else:
                raise b
