"""Shared fixtures: the Crazyflie model, a seeded RNG, and cached scenario runs."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from derg_ros.config import ErgParams, load_vehicle_config
from derg_ros.metrics import summarize
from derg_ros.scenario import load_scenario
from derg_ros.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / 'config' / 'scenarios'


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
