"""Bring-up without `launch`: the nodes as separate processes, logs forwarded, clean stop.

`launch` is not available as a wheel; on a full ROS 2 install `launch/hapticsub.launch.py`
does the same job.
"""
import os
import signal
import subprocess
import sys
import threading
import time

from hapticsub_ros.tools.plan import argument_value, entry_argv


def executable(name):
    """A node's console script next to this interpreter (venv bin/ or lib/hapticsub_ros)."""
    here = os.path.dirname(sys.executable)
    for folder in (here, os.path.join(os.path.dirname(here), 'lib', 'hapticsub_ros')):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            return path
    return name


class Process:
    """One node process with its output forwarded line by line, prefixed by its name."""

    def __init__(self, name, argv, *, out=sys.stdout, watch=None):
        self.name = name
        # The whole environment goes through: the ROS wheels' bootstrapper needs its guard
        # variable and LD_LIBRARY_PATH together (a child with the guard
        # `_ROS_WHEELS_BOOTSTRAP_COMPLETE=1` but without LD_LIBRARY_PATH fails with
        # `ImportError: librcl_action.so`).
        self.proc = subprocess.Popen(argv, env=dict(os.environ), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     start_new_session=True)
        self.lines = []
        self._watch = watch or {}
        self.seen = {key: threading.Event() for key in self._watch}
        self._out = out
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self):
        for line in self.proc.stdout:
            line = line.rstrip('\n')
            self.lines.append(line)
            if self._out is not None:
                print(f'[{self.name}] {line}', file=self._out, flush=True)
            for key, pattern in self._watch.items():
                if pattern in line:
                    self.seen[key].set()

    def wait_for(self, key, timeout_s):
        """Wait until the watched pattern `key` appeared (False if the process ended)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.seen[key].wait(0.05):
                return True
            if self.proc.poll() is not None:
                self._thread.join(1.0)
                return self.seen[key].is_set()
        return False

    def poll(self):
        return self.proc.poll()

    def stop(self, timeout_s=10.0):
        """SIGINT, then SIGTERM, then SIGKILL; only this process (by PID). Returns its code."""
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        self._thread.join(2.0)
        return self.proc.returncode


def node_argv(name, params, extra=()):
    """argv of `ros2 run hapticsub_ros NAME --ros-args -p k:=v ...`, as a console script."""
    argv = [executable(name), '--ros-args']
    for key, value in params.items():
        argv += ['-p', f'{key}:={argument_value(value)}']
    return argv + list(extra)


class Bringup:
    """Runs several node processes; stops all when one fails or on Ctrl-C."""

    def __init__(self, *, out=sys.stdout):
        self.out = out
        self.processes = []

    def start(self, name, params, *, watch=None, extra=(), label=None):
        """Start node `name` (its output prefixed by `label`, default the name)."""
        proc = Process(label or name, node_argv(name, params, extra), out=self.out,
                       watch=watch)
        self.processes.append(proc)
        return proc

    def start_planned(self, entry, *, watch=None):
        """Start a node of the bring-up plan (tools/plan.py's PlannedNode), its output
        prefixed by its label."""
        proc = Process(entry.label, [executable(entry.executable)] + entry_argv(entry),
                       out=self.out, watch=watch)
        self.processes.append(proc)
        return proc

    def run_once(self, name, params, timeout_s=600.0):
        """Run a one-shot node (calibration) to completion; return its exit code."""
        proc = self.start(name, params)
        try:
            proc.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.stop()
        self.processes.remove(proc)
        return proc.proc.returncode

    def wait(self, *, until=None, timeout_s=None):
        """Wait until `until` (a Process, or a list: all of them) exits, any process
        fails, Ctrl-C or the timeout.

        Returns 0 when everything ended well, else the first failing exit code (130 on
        Ctrl-C).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        code = 0
        previous = signal.getsignal(signal.SIGINT)
        interrupted = threading.Event()
        signal.signal(signal.SIGINT, lambda *_: interrupted.set())
        try:
            while not interrupted.is_set():
                if deadline is not None and time.monotonic() > deadline:
                    break
                failed = [p for p in self.processes if p.poll() not in (None, 0)]
                if failed:
                    code = failed[0].poll()
                    print(f'[bringup] {failed[0].name} exited with {code}: stopping all',
                          file=self.out, flush=True)
                    break
                ends = until if isinstance(until, list) else [until]
                if until is not None and all(p.poll() is not None for p in ends):
                    break
                if until is None and all(p.poll() is not None for p in self.processes):
                    break
                time.sleep(0.05)
            if interrupted.is_set():
                code = 130
        finally:
            signal.signal(signal.SIGINT, previous)
        return code

    def stop_all(self):
        """Stop every process still running; return {name: exit code}."""
        return {p.name: p.stop() for p in reversed(self.processes)}
