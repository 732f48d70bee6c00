"""A vehicle configuration file: the vehicle model and the controller gains, read
from YAML.
"""

from __future__ import annotations

from pathlib import Path

from derg_ros.config.files import check_file_version, load_yaml
from derg_ros.core.checks import (
    required_field,
)
from derg_ros.core.param_parsers import parse_gains, parse_vehicle
from derg_ros.core.params import ControlGains, VehicleParams


def load_vehicle_config(path: str | Path) -> tuple[VehicleParams, ControlGains]:
    """Load ``config/crazyflie.yaml``-style files."""
    data = load_yaml(path)
    check_file_version(data, str(path))
    return (parse_vehicle(required_field(data, 'vehicle', '')),
            parse_gains(required_field(data, 'control', '')))
