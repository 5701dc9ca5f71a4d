"""Helpers shared by the benchmark scripts."""
import os
import platform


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
