"""Helpers shared by the benchmark scripts."""
import os
import platform
import subprocess
import sys
import time

BIN = os.path.dirname(sys.executable)


def machine():
    cpu = platform.processor() or 'unknown CPU'
    try:
        with open('/proc/cpuinfo') as fh:
            cpu = next(line.split(':', 1)[1].strip() for line in fh if 'model name' in line)
    except (OSError, StopIteration):
        pass
    return f'{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}'


def emit(text, path):
    """Print a report and write it to `path` (folders created)."""
    print(text)
    if path:
        os.makedirs(os.path.dirname(path) or '.', exist_ok=True)
        with open(path, 'w') as fh:
            fh.write(text)


def start_simulation(env=None, **params):
    """Start the simulation node with `params`; return (process, seconds until 'ready').

    Its log goes to a pipe read up to the ready line; the caller stops it (SIGINT).
    """
    argv = [os.path.join(BIN, 'simulation'), '--ros-args']
    for key, value in params.items():
        argv += ['-p', f'{key}:={value}']
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=dict(os.environ if env is None else env),
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if 'ready:' in line:
            return proc, time.perf_counter() - t0
    proc.wait(30)
    raise RuntimeError(f'simulation {params} ended before ready (exit {proc.returncode})')


def _report(path):
    """The report at `path` ('' when there is none yet)."""
    try:
        with open(path) as fh:
            return fh.read()
    except OSError:
        return ''


def set_section(path, heading, text):
    """Put `text` (starting with the `## ` line `heading`) in the report at `path`: in place
    of the section under that heading (up to the next `## ` heading), else at the end."""
    body = _report(path)
    if heading in body:
        before, after = body.split(heading, 1)
        after = after[after.index('\n## ') + 1:] if '\n## ' in after else ''
        body = before.rstrip('\n') + '\n\n' + text.rstrip('\n') + '\n' + \
            ('\n' + after if after else '')
    else:
        body = body.rstrip('\n') + '\n\n' + text.rstrip('\n') + '\n'
    with open(path, 'w') as fh:
        fh.write(body)


def replace_section(path, heading, text):
    """Write `text` (starting with `heading`) as the last section of the report at `path`,
    in place of the one under that heading (the rest of the report is kept)."""
    body = _report(path)
    if heading in body:
        body = body[:body.index(heading)]
    with open(path, 'w') as fh:
        fh.write(body.rstrip('\n') + '\n\n' + text)


def kept_section(path, heading):
    """The section under `heading` to the end of the report at `path` ('' if none): what a
    script that rewrites the report keeps of another's."""
    try:
        with open(path) as fh:
            body = fh.read()
    except OSError:
        return ''
    return '\n' + body[body.index(heading):] if heading in body else ''
