"""The options that change a scenario from the command line, shared by derg_sim and derg_run
(``--policy``, ``--filter``, ``--delay``, ``--jitter``, ``--loss``), and the one
rule on the radio's latency (delay + jitter + 1/rate <= timeout) they and radio_bridge
apply."""

from __future__ import annotations

import argparse
from dataclasses import replace

from derg_ros.config.scenario import Scenario
from derg_ros.core.checks import (
    ConfigError,
    check_float,
)
from derg_ros.core.params import (
    FILTERS,
)
from derg_ros.radio.link import POLICIES


def add_scenario_overrides(parser: argparse.ArgumentParser) -> None:
    """The options that fly a scenario with another radio or reference filter, declared once
    for ``derg_sim`` and ``derg_run``: ``--policy``, ``--filter``, ``--delay``, ``--jitter``
    and ``--loss``, each the scenario file's when not given (:func:`with_overrides`)."""
    group = parser.add_argument_group("the scenario's radio and filter, overridden")
    group.add_argument('--policy', choices=POLICIES, default=None,
                       help='share p^v (distributed) or p (decentralized), Remark 1 '
                            "(default: the scenario's)")
    group.add_argument('--filter', choices=FILTERS, default=None,
                       help="the agents' reference filter: the D-ERG, NF-only or a peer of "
                            "docs/peers.md (default: the scenario's, the D-ERG)")
    group.add_argument('--delay', type=float, default=None, metavar='S',
                       help="radio latency [s] (default: the scenario's)")
    group.add_argument('--jitter', type=float, default=None, metavar='S',
                       help='extra radio latency of each packet, uniform in [0, S] [s] '
                            '(default: none)')
    group.add_argument('--loss', type=float, default=None, metavar='P',
                       help="radio packet loss probability, in [0, 1) (default: the "
                            "scenario's)")


def with_overrides(scenario: Scenario, *, delay: float | None = None,
                   jitter: float | None = None, loss: float | None = None) -> Scenario:
    """``scenario`` with its radio's ``delay``, ``jitter`` and ``loss`` replaced where
    given (:func:`add_scenario_overrides`), checked as radio_bridge checks them: a
    :class:`~derg_ros.core.checks.ConfigError` names the option."""
    radio = scenario.radio
    delay = radio.delay if delay is None else check_float(delay, '--delay', ge=0.0, le=10.0)
    jitter = radio.jitter if jitter is None else check_float(jitter, '--jitter', ge=0.0,
                                                              le=10.0)
    loss = radio.loss if loss is None else check_float(loss, '--loss', ge=0.0, lt=1.0)
    check_radio_latency(delay=delay, jitter=jitter, rate=radio.rate, timeout=radio.timeout,
                        names=('--delay', '--jitter'))
    return replace(scenario, radio=replace(radio, delay=delay, jitter=jitter, loss=loss))


def check_radio_latency(*, delay: float, jitter: float, rate: float, timeout: float,
                        names: tuple[str, str] = ('delay', 'jitter')) -> None:
    """The radio's latency rule, one place for derg_sim's and derg_run's options
    (:func:`with_overrides`) and radio_bridge's parameters: delay + jitter + 1/rate [s] must
    be at most the scenario's ``radio.timeout``, else every packet is stale when it arrives
    and the agents hold on it. :class:`~derg_ros.core.checks.ConfigError` names the delay
    and jitter as ``names`` spell them."""
    latest = delay + jitter + 1.0 / rate
    if latest > timeout:
        raise ConfigError(f'{names[0]} + {names[1]} + 1/rate = {latest:g} s must be <= the '
                          f"scenario's radio.timeout = {timeout:g} s (else the agents hold on "
                          f'every packet), got delay {delay:g}, jitter {jitter:g}')
