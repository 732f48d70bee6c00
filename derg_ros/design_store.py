"""The shipped offline designs: each configuration's design stored once under
``config/design/`` with its inputs and their SHA-256, found again by that hash, so that a node
needs no solver (:func:`offline_design`); a file edited by hand is refused."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import yaml

from derg_ros.config import ControlGains, ErgParams, VehicleParams
from derg_ros.config_io import ConfigError, config_dir, load_yaml
from derg_ros.design import ErgDesign, design_erg

DESIGN_DIR = 'design'
"""Folder of the shipped designs, inside :func:`~derg_ros.config_io.config_dir`."""


DESIGN_FORMAT = 1
"""Version of the shipped design files' layout."""

_SHIPPED: dict[str, dict[str, tuple[Path, dict]]] = {}



def design_inputs(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, *,
                  thrust_limits: tuple[float, float] | None = None) -> dict[str, float]:
    """Every parameter :func:`design_erg` reads, by name (SI units): the design is a
    function of these alone."""
    t_min, t_max = thrust_limits or (vehicle.thrust_min, vehicle.thrust_max)
    return {'mass': float(vehicle.mass), 'gravity': float(vehicle.gravity),
            'thrust_min': float(t_min), 'thrust_max': float(t_max),
            'k_p': float(gains.k_p), 'k_d': float(gains.k_d), 'epsilon': float(erg.epsilon),
            'delta_alpha': float(erg.delta_alpha), 's_a': float(erg.s_a)}


def inputs_hash(inputs: dict[str, float]) -> str:
    """SHA-256 of the inputs, each float written exactly (``float.hex``), in name order."""
    text = json.dumps({k: float(v).hex() for k, v in sorted(inputs.items())}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def design_record(design: ErgDesign, inputs: dict[str, float]) -> dict:
    """The mapping ``derg_design --write`` stores: the design, its inputs and their hash
    (floats as Python writes them, so that they read back exactly)."""
    return {
        'format': DESIGN_FORMAT,
        'inputs_hash': inputs_hash(inputs),
        'inputs': dict(inputs),
        'design': {
            'P': design.p.tolist(), 'P_T': design.p_t.tolist(),
            'gamma_trad': list(design.gamma_trad),
            'gamma_opt_lyap': list(design.gamma_opt_lyap),
            'gamma_opt_inv': list(design.gamma_opt_inv),
            'gamma_agent': design.gamma_agent, 'position_gain': design.position_gain,
            'thrust_limits': list(design.thrust_limits),
        },
    }


def design_from_record(record: dict) -> ErgDesign:
    """The :class:`ErgDesign` of a :func:`design_record`."""
    d = record['design']
    pair = lambda key: (float(d[key][0]), float(d[key][1]))  # noqa: E731
    return ErgDesign(p=np.array(d['P'], dtype=float), p_t=np.array(d['P_T'], dtype=float),
                     gamma_trad=pair('gamma_trad'), gamma_opt_lyap=pair('gamma_opt_lyap'),
                     gamma_opt_inv=pair('gamma_opt_inv'), gamma_agent=float(d['gamma_agent']),
                     position_gain=float(d['position_gain']),
                     thrust_limits=pair('thrust_limits'))


def write_design(path: Path, design: ErgDesign, inputs: dict[str, float], *,
                 source: str) -> None:
    """Store a design as YAML at ``path`` (written whole, then renamed into place)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = (f'# Offline ERG design (Algorithm 1 lines 1-4) of {source}, written by\n'
            f'# derg_design --write. Nodes use it when the hash of their parameters matches.\n'
            + yaml.safe_dump(design_record(design, inputs), sort_keys=False,
                             default_flow_style=None))
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(text)
    tmp.replace(path)


def shipped_designs(folder: Path | None = None) -> dict[str, tuple[Path, dict]]:
    """The shipped designs by inputs hash: {hash: (file, record)}. A file that cannot be
    read, or whose stored hash is not that of its stored inputs, is refused
    (:class:`ConfigError`, naming the file)."""
    folder = folder if folder is not None else config_dir() / DESIGN_DIR
    out: dict[str, tuple[Path, dict]] = {}
    for path in sorted(folder.glob('*.yaml')) if folder.is_dir() else []:
        record = load_yaml(path)
        try:
            stored = str(record['inputs_hash'])
            inputs = {str(k): float(v) for k, v in record['inputs'].items()}
            design_from_record(record)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ConfigError(f'{path}: not a derg_design file ({exc!r}); write it again '
                              f'with derg_design --write') from None
        if inputs_hash(inputs) != stored:
            raise ConfigError(f'{path}: inputs_hash does not match its inputs (edited by '
                              f'hand?); write it again with derg_design --write')
        out[stored] = (path, record)
    return out


def offline_design(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, *,
                   folder: Path | None = None) -> ErgDesign:
    """The offline design for these parameters: the shipped one whose inputs hash matches
    (no solver needed), else :func:`design_erg` solved now, which needs cvxpy. Without
    cvxpy and without a matching shipped design, a :class:`ConfigError` says which
    parameters and how to ship their design."""
    inputs = design_inputs(vehicle, gains, erg)
    key = inputs_hash(inputs)
    found = _shipped_cache(folder).get(key)
    if found is not None:
        return design_from_record(found[1])
    try:
        return design_erg(vehicle, gains, erg)
    except ImportError as exc:
        raise ConfigError(
            f'no shipped offline design matches these parameters (hash {key[:12]}, '
            f'{", ".join(f"{k}={v:g}" for k, v in inputs.items())}) and it cannot be solved '
            f'here ({exc.name or exc} is not installed): run "derg_design CONFIG --write" '
            f'where cvxpy is installed and ship config/{DESIGN_DIR}/') from None


def _shipped_cache(folder: Path | None) -> dict[str, tuple[Path, dict]]:
    """:func:`shipped_designs`, read once per folder and process."""
    key = str(folder)
    if key not in _SHIPPED:
        _SHIPPED[key] = shipped_designs(folder)
    return _SHIPPED[key]
