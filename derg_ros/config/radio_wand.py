"""The radio and wand sections of a scenario file: the radio's policy, rate, range, latency,
loss and timeout (:class:`~derg_ros.radio.link.RadioParams`) and the wand's path, each
value checked with its field's name."""

from __future__ import annotations

from typing import Any

import numpy as np

from derg_ros.core.checks import (
    ConfigError,
    check_vector,
    read_bool,
    read_choice,
    read_float,
)
from derg_ros.core.teleop import WandPath
from derg_ros.radio.link import POLICIES, RadioParams

RADIO_RATE_MIN, RADIO_RATE_MAX = 1.0, 1000.0
"""Packet rates [Hz] a scenario may ask of the radio (the Crazyflie's is 100 Hz)."""


def parse_radio(data: Any, path: str = 'radio', *, policy: str | None = None) -> RadioParams:
    """Validate the ``radio`` mapping; ``policy`` overrides the file."""
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping')
    base = RadioParams()
    if policy is None:
        policy = read_choice(data, 'policy', POLICIES, path, default=base.policy)
    elif policy not in POLICIES:
        raise ConfigError(f'--policy: expected one of {list(POLICIES)}, got {policy!r}')
    radius = data.get('radius')
    # the bounds are those radio_bridge's parameters accept, so that a file that loads
    # also starts the node
    rate = read_float(data, 'rate', path, ge=RADIO_RATE_MIN, le=RADIO_RATE_MAX,
                      default=base.rate)
    timeout = read_float(data, 'timeout', path, gt=0.0, le=10.0, default=base.timeout)
    if timeout <= 1.0 / rate:
        raise ConfigError(f'{path}.timeout: must be > one packet period 1/rate = '
                          f'{1.0 / rate:g} s (else every agent holds between packets), '
                          f'got {timeout}')
    delay = read_float(data, 'delay', path, ge=0.0, le=10.0, default=base.delay)
    if delay + 1.0 / rate > timeout:
        raise ConfigError(f'{path}.delay: delay + 1/rate = {delay + 1.0 / rate:g} s must be '
                          f'<= timeout = {timeout:g} s (else every packet is stale when it '
                          f'arrives and the agents hold), got {delay}')
    return RadioParams(
        policy=policy,
        rate=rate,
        delay=delay,
        loss=read_float(data, 'loss', path, ge=0.0, lt=1.0, default=base.loss),
        radius=None if radius is None else read_float(data, 'radius', path, gt=0.0),
        timeout=timeout,
        seed=int(read_float(data, 'seed', path, ge=0.0, le=2.0**31 - 1, default=0.0)),
    )


def parse_wand(data: Any, path: str = 'wand') -> tuple[WandPath | None, bool]:
    """Validate the optional ``wand`` mapping: ``path`` (list of {t, position}) and
    ``face_wand``."""
    if data is None:
        return None, True
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping with path and face_wand')
    points = data.get('path')
    if not isinstance(points, list) or len(points) < 1:
        raise ConfigError(f'{path}.path: expected a non-empty list of {{t, position}}')
    times, positions = [], []
    for k, point in enumerate(points):
        where = f'{path}.path[{k}]'
        if not isinstance(point, dict) or 'position' not in point:
            raise ConfigError(f'{where}: expected a mapping with t and position')
        times.append(read_float(point, 't', where, ge=0.0))
        positions.append(check_vector(point['position'], f'{where}.position'))
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ConfigError(f'{path}.path: times must be strictly increasing, got {times}')
    return (WandPath(np.array(times), np.array(positions)),
            read_bool(data, 'face_wand', path, default=True))
