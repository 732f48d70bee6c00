"""Node parameters: declared with their ranges and descriptions, read into the core's
dataclasses, and refused in one line when unknown or ill-formed (params files included)."""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.node import Node

from derg_ros.config.files import load_yaml, resolve_config  # noqa: F401 - the nodes import it from here
from derg_ros.core.checks import ConfigError
from derg_ros.core.param_parsers import parse_erg
from derg_ros.core.params import (
    CERTIFICATES,
    DSM_STRATEGIES,
    ERG_BOUNDS,
    TUNING_BOUNDS,
    ErgParams,
)
from derg_ros.runtime.pacing import FixedRateClock


def describe(text: str, low: float | None = None, high: float | None = None,
             integer: bool = False, read_only: bool = True, *,
             bounds: Mapping[str, float] | None = None, choices: Sequence[str] = (),
             constraints: str = '') -> ParameterDescriptor:
    """A parameter descriptor with a description and what values it takes, as ``ros2 param
    describe`` shows them: a range [``low``, ``high``] (integer or floating), or the
    core's ``bounds`` (``gt``/``ge``/``lt``/``le`` of :func:`~derg_ros.core.checks.check_float`,
    an open end said in ``additional_constraints``), or ``choices`` (``one of: ...``), or
    ``constraints`` in words (a path, a boolean, an array)."""
    d = ParameterDescriptor(description=text, read_only=read_only)
    words = [constraints] if constraints else []
    if bounds is not None:
        low = bounds.get('ge', bounds.get('gt', -math.inf))
        high = bounds.get('le', bounds.get('lt', math.inf))
        words.append(bounds_in_words(bounds))
    if low is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    if choices:
        words.append('one of: ' + ', '.join(repr(c) if c == '' else c for c in choices))
    d.additional_constraints = '; '.join(words)
    return d


def bounds_in_words(bounds: Mapping[str, float]) -> str:
    """``{'gt': 0.0, 'lt': 1.0}`` as ``0 < value < 1``."""
    low = (f'{bounds["gt"]:g} < ' if 'gt' in bounds else
           f'{bounds["ge"]:g} <= ' if 'ge' in bounds else '')
    high = (f' < {bounds["lt"]:g}' if 'lt' in bounds else
            f' <= {bounds["le"]:g}' if 'le' in bounds else '')
    return f'{low}value{high}'


BOOLEAN = 'true or false'
"""``additional_constraints`` of a boolean parameter."""

SCENARIO_PATH = 'a scenario YAML file, absolute or relative to share/derg_ros/config'
"""``additional_constraints`` of every node's ``scenario`` parameter."""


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
    'certificate': 'what the saturation DSMs rest on: sampled | proven (the proven 12-state set)',
}
ERG_CHOICES = {'dsm': DSM_STRATEGIES, 'certificate': CERTIFICATES}
"""The ``erg.*`` parameters that take one of a few strings."""


TUNING_GROUPS = ('walls', 'obstacles', 'agents')


TUNING_FIELDS = {'kappa': 'kappa of the DSM', 'zeta': 'influence margin zeta [m]',
                 'delta': 'static safety margin delta [m]', 'alpha': 'circulation gain alpha'}


def declare_erg_parameters(node: Node, erg: ErgParams) -> None:
    """Declare ``erg.*`` parameters, defaulting to the scenario's values, with the core's
    bounds (:data:`~derg_ros.core.params.ERG_BOUNDS`, :data:`~derg_ros.core.params.TUNING_BOUNDS`)
    and choices."""
    values = asdict(erg)
    for name, text in ERG_PARAMETERS.items():
        node.declare_parameter(f'erg.{name}', values[name], describe(
            text, bounds=ERG_BOUNDS.get(name),
            choices=ERG_CHOICES.get(name, ()),
            constraints=BOOLEAN if isinstance(values[name], bool) else ''))
    for group in TUNING_GROUPS:
        for name, text in TUNING_FIELDS.items():
            node.declare_parameter(f'erg.{group}.{name}', float(values[group][name]),
                                   describe(f'{group}: {text}', bounds=TUNING_BOUNDS[name],
                                            constraints='below zeta' if name == 'delta'
                                            else ''))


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
        'write the tick statistics (share, period p50/p99) to this JSON file at exit',
        constraints="a file path ('': none)"))
    return FixedRateClock(dt, node.get_parameter('max_catch_up').value)


def report_pacing(node: Node, clock: FixedRateClock) -> None:
    """Log the node's tick statistics; when ``tick_stats`` is set, write them there (JSON)
    and every callback's record beside it (``.npz``, for statistics over a window). A node
    that never ticked (stopped before its first tick) logs no statistics line."""
    if clock.callbacks:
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

ROS_OWN_DESCRIPTIONS = {
    'use_sim_time': "use /clock as this node's time; set at start only (-p use_sim_time:="
                    'true for every node of the graph): a clock switched mid-flight would '
                    'judge every stamp against the other clock and hold the swarm'}
"""What ``ros2 param describe`` says of rclpy's own parameters that rclpy leaves writable
(its ``start_type_description_service`` is read-only already)."""


def fix_ros_own_parameters(node: Node) -> None:
    """Make rclpy's own parameters read-only after start, like every parameter of ours,
    and describe them (:data:`ROS_OWN_DESCRIPTIONS`): ``ros2 param set ... use_sim_time
    true`` mid-flight is refused ('Trying to set a read-only parameter') instead of
    switching the node's clock under its 500 Hz tick."""
    for name, text in ROS_OWN_DESCRIPTIONS.items():
        if node.has_parameter(name) and not node.describe_parameter(name).read_only:
            node.set_descriptor(name, ParameterDescriptor(
                description=text, read_only=True, type=ParameterType.PARAMETER_BOOL,
                additional_constraints=BOOLEAN))


def unknown_parameters(node: Node) -> list[str]:
    """The parameters given to ``node`` (``-p``, ``--params-file`` under its name or
    ``/**``) that it never declared: a misspelt key would otherwise be silently ignored.
    rclpy keeps the overrides a node was started with in ``_parameter_overrides`` (no
    public accessor in rclpy 7.1)."""
    given = getattr(node, '_parameter_overrides', {}) or {}
    return sorted(k for k in given if k not in ROS_OWN_PARAMETERS and not node.has_parameter(k))


def declared_names(node: Node) -> list[str]:
    """The parameters ``node`` declares (not rclpy's own), sorted."""
    return sorted(n for n in node._parameters if n not in ROS_OWN_PARAMETERS)  # noqa: SLF001


def closest_parameter(name: str, declared: Sequence[str]) -> str | None:
    """The declared parameter a misspelt ``name`` most likely meant: the closest by
    difflib's ratio, comparing whole names and the last dotted part (``kapa_s`` finds
    ``erg.kappa_s``); None when nothing is close."""
    def last(n: str) -> str:
        return n.rsplit('.', 1)[-1]
    best, score = None, 0.0
    for candidate in declared:
        ratio = max(difflib.SequenceMatcher(None, name, candidate).ratio(),
                    difflib.SequenceMatcher(None, last(name), last(candidate)).ratio())
        if ratio > score:
            best, score = candidate, ratio
    return best if score >= 0.75 else None


def refuse_unknown_parameters(node: Node) -> None:
    """Raise ConfigError naming each parameter given to ``node`` that it never declared
    (:func:`unknown_parameters`), with the closest declared name for each. A node calls it
    once every parameter is declared and before its slow work (kernels, designs), so that
    a misspelt key is refused at once; :func:`~derg_ros.nodes.lifecycle.run_node` calls it
    again for every node."""
    unknown = unknown_parameters(node)
    if not unknown:
        return
    declared = declared_names(node)
    parts = []
    for name in unknown:
        near = closest_parameter(name, declared)
        parts.append(f'{name} (did you mean {near}?)' if near else name)
    groups = sorted({n.split('.', 1)[0] + ('.*' if '.' in n else '') for n in declared})
    raise ConfigError(f'unknown parameter{"s" if len(unknown) > 1 else ""} '
                      f'{", ".join(parts)} for {node.get_fully_qualified_name()}; it '
                      f'declares {len(declared)}: {", ".join(groups)} '
                      '(docs/ros_interfaces.md)')
