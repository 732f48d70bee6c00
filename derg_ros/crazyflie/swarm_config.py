"""Crazyswarm2's ``crazyflies.yaml``: the drones flown, as the bridge reads it.

The schema is Crazyswarm2's (its ``crazyflie/config/crazyflies.yaml``), not a new one:

- ``robots``: one entry a drone, keyed by its name, with ``enabled``, ``uri`` (cflib's:
  ``radio://0/80/2M/E7E7E7E701``, ``udp://127.0.0.1:19850``), ``initial_position`` [m;
  world] and ``type`` (a key of ``robot_types``); optional ``firmware_params`` (group ->
  name -> value).
- ``robot_types``: per type, ``motion_capture.enabled`` (a mocap pose for the drone's
  estimator), ``battery.voltage_warning`` and ``battery.voltage_critical`` [V], optional
  ``firmware_params``.
- ``all``: ``firmware_params`` for every drone (a type's, then a drone's, override them);
  other keys (``firmware_logging``, ``broadcasts``) belong to Crazyswarm2's server and are
  ignored here.

A D-ERG agent is ``cf{i}``: the bridge flies the enabled robots named so, and refuses any
other enabled name, a disabled or missing one being simply not flown.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from derg_ros.config.files import load_yaml
from derg_ros.core.checks import (
    ConfigError,
    field_path,
    read_bool,
    read_float,
    read_vector,
    required_field,
)

NAME = re.compile(r'^cf([0-9]+)$')
URI = re.compile(r'^(radio|udp|usb|tcp|serial)://\S+$')
DEFAULT_WARNING, DEFAULT_CRITICAL = 3.4, 3.2
"""[V] Crazyswarm2's battery thresholds in its shipped ``crazyflies.yaml``, used where a type
gives none."""


@dataclass(frozen=True)
class Drone:
    """One enabled robot of ``crazyflies.yaml``."""

    agent_id: int
    """i of its name cf{i}."""
    name: str
    uri: str
    """cflib's link URI."""
    initial_position: np.ndarray
    """[m; world] (3,), where it stands before take-off."""
    type: str
    mocap: bool
    """Whether a motion-capture pose is sent to its estimator (``/cf{i}/pose``)."""
    voltage_warning: float
    """[V] Below it (filtered), the agent holds and the drone lands."""
    voltage_critical: float
    """[V] Below it, the drone is stopped where it is."""
    firmware_params: dict[str, float] = field(default_factory=dict)
    """'group.name' -> value, written to the drone on connect (all < type < robot)."""


def _params(section: object, where: str) -> dict[str, float]:
    """'group.name' -> value of a ``firmware_params`` mapping."""
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise ConfigError(f'{where}: expected a mapping of groups, got {section!r}')
    out = {}
    for group, names in section.items():
        if not isinstance(names, dict):
            raise ConfigError(f'{field_path(where, str(group))}: expected a mapping of '
                              f'parameters, got {names!r}')
        for name in names:
            out[f'{group}.{name}'] = read_float(names, name, field_path(where, str(group)))
    return out


def load_swarm(path: str | Path) -> list[Drone]:
    """The enabled drones of a ``crazyflies.yaml``, by agent id; :class:`ConfigError` naming
    the field for anything the bridge cannot fly."""
    data = load_yaml(path)
    robots = required_field(data, 'robots', '')
    types = data.get('robot_types') or {}
    if not isinstance(robots, dict) or not isinstance(types, dict):
        raise ConfigError(f'{path}: robots and robot_types must be mappings')
    common = _params((data.get('all') or {}).get('firmware_params'), 'all.firmware_params')
    drones = []
    for name, robot in robots.items():
        where = field_path('robots', str(name))
        if not read_bool(robot, 'enabled', where, default=True):
            continue
        match = NAME.match(str(name))
        if match is None:
            raise ConfigError(f'{where}: an agent is named cf<id> (cf1, cf2, ...), got '
                              f'{name!r}; disable it or rename it')
        uri = required_field(robot, 'uri', where)
        if not isinstance(uri, str) or not URI.match(uri):
            raise ConfigError(f'{field_path(where, "uri")}: expected a cflib URI such as '
                              f'radio://0/80/2M/E7E7E7E701 or udp://127.0.0.1:19850, got '
                              f'{uri!r}')
        kind = required_field(robot, 'type', where)
        if kind not in types:
            raise ConfigError(f'{field_path(where, "type")}: {kind!r} is not in robot_types '
                              f'({sorted(types)})')
        spec = types[kind] or {}
        twhere = field_path('robot_types', str(kind))
        mocap = spec.get('motion_capture') or {}
        battery = spec.get('battery') or {}
        bwhere = field_path(twhere, 'battery')
        critical = read_float(battery, 'voltage_critical', bwhere, default=DEFAULT_CRITICAL,
                              gt=0.0)
        warning = read_float(battery, 'voltage_warning', bwhere, default=DEFAULT_WARNING,
                             ge=critical)
        params = {**common, **_params(spec.get('firmware_params'),
                                      field_path(twhere, 'firmware_params')),
                  **_params(robot.get('firmware_params'), field_path(where, 'firmware_params'))}
        drones.append(Drone(
            agent_id=int(match.group(1)), name=str(name), uri=uri,
            initial_position=read_vector(robot, 'initial_position', where),
            type=str(kind), mocap=read_bool(mocap, 'enabled', field_path(twhere,
                                                                          'motion_capture'),
                                            default=False),
            voltage_warning=warning, voltage_critical=critical, firmware_params=params))
    uris = [d.uri for d in drones]
    for d in drones:
        if uris.count(d.uri) > 1:
            raise ConfigError(f'robots.{d.name}.uri: {d.uri} is used by more than one robot')
    return sorted(drones, key=lambda d: d.agent_id)
