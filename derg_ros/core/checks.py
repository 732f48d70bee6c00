"""Validated reading of configuration values: the typed checks every record of the
configuration uses, and the one error they raise (:class:`ConfigError`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A configuration value is missing, ill-typed or out of range; the message names it."""


# ----------------------------------------------------------------------------- field readers


def required_field(d: Any, key: str, path: str) -> Any:
    """``d[key]``, refused when ``d`` is not a mapping or has no ``key``."""
    if not isinstance(d, dict):
        raise ConfigError(f'{path or "<root>"}: expected a mapping, got {type(d).__name__}')
    if key not in d:
        raise ConfigError(f'{field_path(path, key)}: missing required field')
    return d[key]


def field_path(path: str, key: str | int) -> str:
    """The dotted path of ``key`` under ``path`` (``vehicle.mass``, ``agents[2]``)."""
    if isinstance(key, int):
        return f'{path}[{key}]'
    return f'{path}.{key}' if path else key


def read_float(d: Any, key: str, path: str = '', *, default: float | None = None,
               gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None) -> float:
    """Read a finite float field ``key`` of mapping ``d``, checking the bounds given."""
    name = field_path(path, key)
    if default is not None and isinstance(d, dict) and key not in d:
        value = default
    else:
        value = required_field(d, key, path)
    return check_float(value, name, gt=gt, ge=ge, lt=lt, le=le)


def check_float(value: Any, name: str, *, gt: float | None = None, ge: float | None = None,
                lt: float | None = None, le: float | None = None) -> float:
    """Check that ``value`` is a finite real number within the given bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f'{name}: must be finite, got {value}')
    if gt is not None and not value > gt:
        raise ConfigError(f'{name}: must be > {gt}, got {value}')
    if ge is not None and not value >= ge:
        raise ConfigError(f'{name}: must be >= {ge}, got {value}')
    if lt is not None and not value < lt:
        raise ConfigError(f'{name}: must be < {lt}, got {value}')
    if le is not None and not value <= le:
        raise ConfigError(f'{name}: must be <= {le}, got {value}')
    return value


def read_vector(d: Any, key: str, path: str = '', *, size: int = 3, gt: float | None = None,
                default: list[float] | None = None) -> np.ndarray:
    """Read a list of ``size`` finite floats."""
    name = field_path(path, key)
    if default is not None and isinstance(d, dict) and key not in d:
        value = default
    else:
        value = required_field(d, key, path)
    return check_vector(value, name, size=size, gt=gt)


def check_vector(value: Any, name: str, *, size: int = 3, gt: float | None = None) -> np.ndarray:
    """Check that ``value`` is a list of ``size`` finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ConfigError(f'{name}: expected a list of {size} numbers, got {value!r}')
    return np.array([check_float(v, field_path(name, i), gt=gt) for i, v in enumerate(value)])


def read_bool(d: Any, key: str, path: str = '', *, default: bool | None = None) -> bool:
    """Read a boolean field."""
    if default is not None and isinstance(d, dict) and key not in d:
        return default
    value = required_field(d, key, path)
    if not isinstance(value, bool):
        raise ConfigError(f'{field_path(path, key)}: expected true or false, got {value!r}')
    return value


def read_choice(d: Any, key: str, choices: tuple[str, ...], path: str = '', *,
                default: str | None = None) -> str:
    """Read a string field restricted to ``choices``."""
    if default is not None and isinstance(d, dict) and key not in d:
        return default
    value = required_field(d, key, path)
    if value not in choices:
        raise ConfigError(f'{field_path(path, key)}: expected one of {list(choices)}, '
                          f'got {value!r}')
    return value
