"""Shared fixtures: the Crazyflie model, a seeded RNG, and cached scenario runs."""

from __future__ import annotations

import itertools
import os
import queue
import subprocess
import threading
import time
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from derg_ros.config.scenario import load_scenario
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.params import ErgParams
from derg_ros.sim.metrics import summarize
from derg_ros.sim.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / 'config' / 'scenarios'


def load_script(relative: str):
    """A script or benchmark of the checkout (``scripts/peers_tables.py``) as a module."""
    import importlib.util
    import sys
    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


def log_lines(out: Path, *, nodes: list[str] | None = None, match: str = '',
              last: int = 40) -> str:
    """The last ``last`` lines holding ``match`` of each node log under ``out/logs`` (all
    logs, or those of ``nodes``): for a failing graph test's message, so that CI's output
    says what the nodes said."""
    logs = sorted((out / 'logs').glob('*.log'))
    texts = []
    for log in logs:
        if nodes is not None and log.stem not in nodes:
            continue
        lines = [s for s in log.read_text(errors='replace').splitlines() if match in s]
        texts.append(f'--- {log.name} ---\n' + '\n'.join(lines[-last:]))
    return '\n'.join(texts)


DOMAIN_IDS = itertools.count(120)
"""ROS domain ids for tests that start their own graph: 120-232, one per request, above
the 1-100 that scripts/env.sh gives a whole run (rclpy tests in this process use that)."""


def next_domain_id() -> int:
    """A ROS domain id no other test of this session uses."""
    domain = next(DOMAIN_IDS)
    if domain > 232:                   # Fast DDS's port mapping ends at 232
        raise RuntimeError('more than 113 test graphs in one session: widen DOMAIN_IDS')
    return domain


def child_env(domain: int | None = None) -> dict[str, str]:
    """The environment of a child process that starts ROS: discovery on this machine, on
    ``domain`` or on a domain of its own."""
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                ROS_DOMAIN_ID=str(next_domain_id() if domain is None else domain))


@pytest.fixture
def ros_domain() -> int:
    """A domain id of this test's own (DDS traffic of two tests never meets)."""
    return next_domain_id()


@pytest.fixture
def ros():
    """rclpy initialised for an in-process test, shut down after it."""
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment for a child process of this test: discovery on this machine, on
    the test's own domain."""
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                ROS_DOMAIN_ID=str(ros_domain))


_LINES: dict[int, queue.Queue] = {}


def _lines_of(proc: subprocess.Popen) -> queue.Queue:
    """The lines of a child's text stdout as a queue filled by a reader thread (a blocking
    ``readline`` in the test itself would never time out); None once the stream ends."""
    if proc.pid not in _LINES:
        lines: queue.Queue = queue.Queue()

        def pump() -> None:
            for line in proc.stdout:
                lines.put(line)
            lines.put(None)
        threading.Thread(target=pump, daemon=True).start()
        _LINES[proc.pid] = lines
    return _LINES[proc.pid]


def read_until(proc: subprocess.Popen, marker: str, timeout: float = 60.0) -> list[str]:
    """The lines of a child's output up to the first holding ``marker``, or up to the end
    of its output or ``timeout`` seconds, whichever comes first. Later calls go on where
    this one stopped; :func:`read_rest` takes what is left after the child ends."""
    lines, seen = _lines_of(proc), []
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            lines.put(None)                 # the end stays visible to later calls
            break
        seen.append(line)
        if marker in line:
            break
    return seen


def read_rest(proc: subprocess.Popen, timeout: float = 120.0) -> str:
    """What is left of a child's output once it has ended (it must end within
    ``timeout`` seconds): the replacement of ``communicate`` for a child read by
    :func:`read_until`."""
    proc.wait(timeout=timeout)
    return ''.join(read_until(proc, '\0never\0', timeout=timeout))


@pytest.fixture(scope='session')
def crazyflie():
    """(VehicleParams, ControlGains) of config/crazyflie.yaml."""
    return load_vehicle_config(ROOT / 'config' / 'crazyflie.yaml')


@pytest.fixture(scope='session')
def erg_default():
    """Default ERG tuning."""
    return ErgParams()


@pytest.fixture
def rng():
    """A seeded generator, so failures reproduce."""
    return np.random.default_rng(20261213)


@cache
def run_scenario(name: str, dsm: str | None = None, yaw_erg: bool | None = None,
                 governor: bool = True, policy: str | None = None):
    """Simulate a scenario once per session: (scenario, result, summary)."""
    scenario = load_scenario(SCENARIOS / f'{name}.yaml', dsm=dsm, yaw_erg=yaw_erg,
                             governor=governor, policy=policy)
    result = simulate(scenario)
    return scenario, result, summarize(result, scenario)
