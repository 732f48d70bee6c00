"""Node parameters: declared with their ranges and descriptions, read into the core's
dataclasses, and refused in one line when unknown or ill-formed (params files included)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from derg_ros.config import ErgParams, parse_erg
from derg_ros.config_io import ConfigError, config_dir, load_yaml
from derg_ros.pacing import FixedRateClock


def resolve_config(path: str) -> Path:
    """A config path as given, or relative to :func:`config_dir`."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return config_dir() / p


def describe(text: str, low: float | None = None, high: float | None = None,
             integer: bool = False, read_only: bool = True) -> ParameterDescriptor:
    """A parameter descriptor with a description and an optional range."""
    d = ParameterDescriptor(description=text, read_only=read_only)
    if low is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


ERG_PARAMETERS = {
    'dsm': 'saturation DSM: trad_lyap (47) | opt_lyap (53) | opt_inv (55)',
    'kappa_s': 'kappa_s of the saturation DSM',
    'epsilon': 'epsilon of P (17), in (0, 1)',
    'delta_alpha': 'Delta alpha of the LMI (50) [rad]',
    'yaw_erg': 'govern yaw with (56)',
    'kappa_s_yaw': 'kappa_{s,psi} [rad/s]',
    'eta': 'smoothing radius of the attraction (27) [m]',
    'eta_psi': 'yaw smoothing [rad]',
    's_a': 'S_a, the maximum position error radius (38) [m]',
    'dt': 'governor period [s]',
    'reference_speed_max': 'cap on ||dp^v/dt|| [m/s] (the stale-data bound relies on it)',
}


TUNING_GROUPS = ('walls', 'obstacles', 'agents')


TUNING_FIELDS = {'kappa': 'kappa of the DSM', 'zeta': 'influence margin zeta [m]',
                 'delta': 'static safety margin delta [m]', 'alpha': 'circulation gain alpha'}


def declare_erg_parameters(node: Node, erg: ErgParams) -> None:
    """Declare ``erg.*`` parameters, defaulting to the scenario's values."""
    values = asdict(erg)
    for name, text in ERG_PARAMETERS.items():
        node.declare_parameter(f'erg.{name}', values[name], describe(text))
    for group in TUNING_GROUPS:
        for name, text in TUNING_FIELDS.items():
            node.declare_parameter(f'erg.{group}.{name}', float(values[group][name]),
                                   describe(f'{group}: {text}'))


def read_erg_parameters(node: Node) -> ErgParams:
    """ErgParams from the ``erg.*`` parameters, validated by the core (ConfigError names
    the field, e.g. ``erg.walls.delta``)."""
    data: dict[str, Any] = {n: node.get_parameter(f'erg.{n}').value for n in ERG_PARAMETERS}
    for group in TUNING_GROUPS:
        data[group] = {n: node.get_parameter(f'erg.{group}.{n}').value for n in TUNING_FIELDS}
    return parse_erg(data, 'erg')


def declare_realtime(node: Node) -> None:
    """Declare ``realtime_priority``, which :func:`run_node` applies at start."""
    node.declare_parameter('realtime_priority', 0, describe(
        'SCHED_RR priority of every thread of this process (1-99; 0: the normal scheduler); '
        'needs CAP_SYS_NICE or an rtprio limit (ulimit -r)', 0, 99, integer=True))


def declare_pacing(node: Node, dt: float, max_catch_up: int, most: int) -> FixedRateClock:
    """Declare ``max_catch_up`` (default as given, at most ``most``), ``tick_stats`` and
    ``realtime_priority`` (applied by :func:`run_node`); the node's :class:`FixedRateClock`."""
    declare_realtime(node)
    node.declare_parameter('max_catch_up', max_catch_up, describe(
        'steps made up at most in one late timer callback (missed ticks are caught up)', 1,
        most, integer=True))
    node.declare_parameter('tick_stats', '', describe(
        'write the tick statistics (share, period p50/p99) to this JSON file at exit'))
    return FixedRateClock(dt, node.get_parameter('max_catch_up').value)


def report_pacing(node: Node, clock: FixedRateClock) -> None:
    """Log the node's tick statistics; when ``tick_stats`` is set, write them there (JSON)
    and every callback's record beside it (``.npz``, for statistics over a window)."""
    node.get_logger().info(f'ticks: {clock.summary()}')
    path = node.get_parameter('tick_stats').value
    if path:
        Path(path).write_text(json.dumps({'node': node.get_name(), **clock.stats()}))
        np.savez_compressed(tick_record_path(path), dt=clock.dt, **clock.record())
    node.pacing_reported = True          # a teardown cut short after this lost nothing


def tick_record_path(stats_path: str | Path) -> Path:
    """Where :func:`report_pacing` puts the callback record of a ``tick_stats`` file."""
    path = Path(stats_path)
    return path.with_name(path.name.removesuffix('.json') + '.npz')


def check_params_files(argv: list[str]) -> None:
    """Refuse, in one line, a ``--params-file`` that is missing, unreadable or not YAML
    (rcl would print its parser's internals and two lines of its own)."""
    args = list(argv)
    for k, arg in enumerate(args[:-1]):
        if arg == '--params-file':
            path = Path(args[k + 1])
            if not path.is_file():
                raise ConfigError(f'--params-file {path}: no such file')
            load_yaml(path)                   # one line with the line and column


ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters rclpy declares on every node itself."""


def unknown_parameters(node: Node) -> list[str]:
    """The parameters given to ``node`` (``-p``, ``--params-file`` under its name or
    ``/**``) that it never declared: a misspelt key would otherwise be silently ignored.
    rclpy keeps the overrides a node was started with in ``_parameter_overrides`` (no
    public accessor in rclpy 7.1)."""
    given = getattr(node, '_parameter_overrides', {}) or {}
    return sorted(k for k in given if k not in ROS_OWN_PARAMETERS and not node.has_parameter(k))


def declared_names(node: Node) -> str:
    """The parameters ``node`` declares, comma-separated (for refusal messages)."""
    names = sorted(n for n in node._parameters if n not in ROS_OWN_PARAMETERS)  # noqa: SLF001
    return ', '.join(names)
