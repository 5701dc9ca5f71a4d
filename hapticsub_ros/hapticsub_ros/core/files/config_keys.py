"""Reading keys of the parameter files (scenes, tissues): one error type and one checked
read per key, each naming the file and the full key."""
import math

import numpy as np

from hapticsub_ros.core.errors import HapticsubError, shown


class ConfigError(HapticsubError, ValueError):
    """A tissue or scene file that cannot be used; the message names the file and key."""


def get_key(path, mapping, key, kind, *, default=None, required=True, where=''):
    full = f'{where}{key}'
    if key not in mapping:
        if required:
            raise ConfigError(f"{path}: key '{full}' is missing")
        return default
    value = mapping[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: key '{full}' must be a number, got {shown(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{path}: key '{full}' must be finite, got {shown(value)}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: key '{full}' must be an integer, got {shown(value)}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: key '{full}' must be a string, got {shown(value)}")
    elif kind is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: key '{full}' must be a mapping, got {shown(value)}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: key '{full}' must be true or false, got {shown(value)}")
    elif kind is list:
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{path}: key '{full}' must be a non-empty list, "
                              f"got {shown(value)}")
        try:
            value = np.array([float(v) for v in value if not isinstance(v, bool)])
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: key '{full}' must be a list of numbers") from None
        if len(value) != len(mapping[key]) or not np.isfinite(value).all():
            raise ConfigError(f"{path}: key '{full}' must be a list of finite numbers")
    return value


def in_range(path, key, value, low, high, unit):
    if not low <= value <= high:
        raise ConfigError(f"{path}: key '{key}' must be in [{low:g}, {high:g}] {unit}, "
                          f"got {value:g} (SI units: {unit})")
    return value


def index_in(text):
    """The integer of a key's index part (`ring3`, `node_12`: '3', '12'), None unless it is
    at most nine ASCII digits (int() of a digit string over 4300 digits raises, and of '²'
    too)."""
    if 0 < len(text) <= 9 and text.isascii() and text.isdigit():
        return int(text)
    return None
