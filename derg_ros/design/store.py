"""The shipped offline designs: each configuration's design stored once under
``config/design/`` with its inputs and their SHA-256, found again by that hash, so that a node
needs no solver (:func:`offline_design`); a file edited by hand is refused.

The inputs are everything the motor-limit certificate depends on: the whole vehicle, every
PSC gain, the tuning the design reads and the certified attitude set. A design is only
shipped, or used, after the full 12-state loop check of its saturation set
(:func:`~derg_ros.design.verification.certify_saturation_set`) passed for every strategy; the
results are stored with it."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from derg_ros.config.files import config_dir, load_yaml
from derg_ros.core.checks import ConfigError
from derg_ros.core.control import Controller
from derg_ros.core.governor_constants import Governor
from derg_ros.core.params import (
    DSM_STRATEGIES,
    AttitudeSet,
    ControlGains,
    ErgDesign,
    ErgParams,
    FilterParams,
    VehicleParams,
)
from derg_ros.design.offline import design_erg

DESIGN_DIR = 'design'
"""Folder of the shipped designs, inside :func:`~derg_ros.config.files.config_dir`."""


DESIGN_FORMAT = 3
"""Version of the shipped design files' layout (2: the inputs cover the whole vehicle, the
PSC and the attitude set, and the full-loop check is stored; 3: the proven invariant set
of the 12-state loop is stored too)."""
CHECK_STARTS = 400
"""Starts of the full-loop check a design must pass (:func:`certify_design`)."""
CHECK_SEED = 0
"""Seed of the full-loop check's starts: the same starts wherever it runs."""

_SHIPPED: dict[str, dict[str, tuple[Path, dict]]] = {}



def design_inputs(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams
                  ) -> dict[str, float]:
    """Every parameter the design and its certificate depend on, by name (SI units):
    what :func:`design_erg` reads (mass, g, thrust limits, k_p, k_d, epsilon, Delta alpha,
    S_a), the rest of the vehicle (inertia, K_T, K_tau, arm length, radius, motor
    voltage limits), the attitude gains k_R and k_omega, and the certified attitude set
    (``attitude_set`` 0 when the scenario turns it off)."""
    def axes(name: str, values) -> dict[str, float]:
        return {f'{name}_{a}': float(v) for a, v in zip('xyz', values)}

    inputs = {'mass': float(vehicle.mass), 'gravity': float(vehicle.gravity),
              'thrust_min': float(vehicle.thrust_min), 'thrust_max': float(vehicle.thrust_max),
              'k_p': float(gains.k_p), 'k_d': float(gains.k_d), 'epsilon': float(erg.epsilon),
              'delta_alpha': float(erg.delta_alpha), 's_a': float(erg.s_a),
              **axes('inertia', vehicle.inertia),
              'thrust_constant': float(vehicle.thrust_constant),
              'torque_constant': float(vehicle.torque_constant),
              'arm_length': float(vehicle.arm_length), 'radius': float(vehicle.radius),
              'motor_voltage_min': float(vehicle.motor_voltage_min),
              'motor_voltage_max': float(vehicle.motor_voltage_max),
              **axes('k_r', gains.k_r), **axes('k_omega', gains.k_omega),
              'attitude_set': float(erg.attitude_set is not None)}
    bounds = erg.attitude_set
    if bounds is not None:
        inputs.update({f'attitude_set_{f}': float(getattr(bounds, f))
                       for f in AttitudeSet.__dataclass_fields__})
    return inputs


def inputs_hash(inputs: dict[str, float]) -> str:
    """SHA-256 of the inputs, each float written exactly (``float.hex``), in name order."""
    text = json.dumps({k: float(v).hex() for k, v in sorted(inputs.items())}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def certify_design(design: ErgDesign, vehicle: VehicleParams, gains: ControlGains,
                   bounds: AttitudeSet | None) -> dict[str, dict]:
    """The full-loop check of the saturation set (:func:`certify_saturation_set`, the
    reference held for 2 s from :data:`CHECK_STARTS` states of the set) for every strategy
    of :data:`~derg_ros.core.params.DSM_STRATEGIES`, by strategy. Empty without an attitude set
    (the paper's DSMs alone, outside the certificate)."""
    if bounds is None:
        return {}
    from derg_ros.design.verification import certify_saturation_set
    ctrl = Controller(vehicle, gains)
    return {s: certify_saturation_set(design, ctrl, bounds, strategy=s, n=CHECK_STARTS,
                                      seed=CHECK_SEED) for s in DSM_STRATEGIES}


def check_failures(check: dict[str, dict], strategies=DSM_STRATEGIES) -> list[str]:
    """What failed in a :func:`certify_design` result, one phrase per strategy of
    ``strategies`` that left the motor limits, with by how much."""
    out = []
    for s in strategies:
        row = check.get(s)
        if row is None or not row['left_limits']:
            continue
        out.append(f"{s}: {row['left_limits']} of {row['in_set']} starts in its saturation "
                   f"set leave [{row['limit_min']:g}, {row['limit_max']:g}] V with the "
                   f"reference held (U from {row['u_min']:.2f} to {row['u_max']:.2f} V)")
    return out


def proven_section(vehicle: VehicleParams, gains: ControlGains) -> dict:
    """The proven invariant set of this vehicle's 12-state loop
    (:func:`~derg_ros.design.proven_set.largest_proven_set`, which needs mpmath and cvxpy)
    as a design file stores it: P, the decay, the box and the log of the scales tried.
    :class:`ConfigError` when even the smallest box is not proven."""
    from derg_ros.design.invariant import reach
    from derg_ros.design.proven_set import largest_proven_set

    found, log = largest_proven_set(vehicle, gains)
    if found is None:
        raise ConfigError(f'no proven invariant set for this vehicle: {log[-1]}')
    return {'P': found.p.tolist(), 'decay': float(found.decay),
            'half_widths': found.half_widths.tolist(),
            'semi_axes': reach(np.eye(12), found.p).tolist(), 'log': log}


def design_record(design: ErgDesign, inputs: dict[str, float],
                  check: dict[str, dict] | None = None, proven: dict | None = None) -> dict:
    """The mapping ``derg_design --write`` stores: the design, its inputs and their hash
    (floats as Python writes them, so that they read back exactly), and the full-loop
    check it passed (:func:`certify_design`)."""
    return {
        'format': DESIGN_FORMAT,
        'inputs_hash': inputs_hash(inputs),
        'inputs': dict(inputs),
        'check': {s: {k: (v if isinstance(v, str) else float(v)) for k, v in row.items()}
                  for s, row in (check or {}).items()},
        'design': {
            'P': design.p.tolist(), 'P_T': design.p_t.tolist(),
            'gamma_trad': list(design.gamma_trad),
            'gamma_opt_lyap': list(design.gamma_opt_lyap),
            'gamma_opt_inv': list(design.gamma_opt_inv),
            'gamma_agent': design.gamma_agent, 'position_gain': design.position_gain,
            'thrust_limits': list(design.thrust_limits),
        },
        'proven': proven,
    }


def design_from_record(record: dict) -> ErgDesign:
    """The :class:`ErgDesign` of a :func:`design_record`."""
    d = record['design']
    pair = lambda key: (float(d[key][0]), float(d[key][1]))  # noqa: E731
    return ErgDesign(p=np.array(d['P'], dtype=float), p_t=np.array(d['P_T'], dtype=float),
                     gamma_trad=pair('gamma_trad'), gamma_opt_lyap=pair('gamma_opt_lyap'),
                     gamma_opt_inv=pair('gamma_opt_inv'), gamma_agent=float(d['gamma_agent']),
                     position_gain=float(d['position_gain']),
                     thrust_limits=pair('thrust_limits'),
                     proven=(None if record.get('proven') is None
                             else np.array(record['proven']['P'], dtype=float)))


def write_design(path: Path, design: ErgDesign, inputs: dict[str, float], *,
                 source: str, check: dict[str, dict], proven: dict | None = None) -> None:
    """Store a design, its passed full-loop ``check`` and its ``proven`` set
    (:func:`proven_section`) as YAML at ``path`` (written whole, then renamed into
    place)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = (f'# Offline ERG design (Algorithm 1 lines 1-4) of {source}, written by\n'
            f'# derg_design --write. Nodes use it when the hash of their parameters matches.\n'
            + yaml.safe_dump(design_record(design, inputs, check, proven), sort_keys=False,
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
            if record['format'] != DESIGN_FORMAT:
                raise ConfigError(f'{path}: design format {record["format"]!r} is not '
                                  f'{DESIGN_FORMAT}; write it again with derg_design --write')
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


_CHECKED: dict[str, dict[str, dict]] = {}
"""Full-loop checks of the designs solved in this process, by the hash of their inputs
without S_a (which changes Gamma_a only)."""


def offline_design(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, *,
                   folder: Path | None = None, check: bool = True) -> ErgDesign:
    """The offline design for these parameters: the shipped one whose inputs hash matches
    (no solver needed; it passed the full-loop check when it was written), else
    :func:`design_erg` solved now, which needs cvxpy, and checked now
    (:func:`certify_design`). A design whose check fails for ``erg.dsm`` is refused with a
    :class:`ConfigError` that says what failed and by how much (``check`` False: not
    checked, for runs that claim no certificate: NF-only and the peers). Without cvxpy and
    without a matching shipped design, the :class:`ConfigError` says which parameters and
    how to ship their design."""
    inputs = design_inputs(vehicle, gains, erg)
    key = inputs_hash(inputs)
    found = _shipped_cache(folder).get(key)
    if found is not None:
        design, results = design_from_record(found[1]), found[1].get('check', {})
    else:
        design, results = _solved(vehicle, gains, erg, key, inputs), None
        if check:          # S_a sets only Gamma_a, not the saturation set: one check for all
            saturation = inputs_hash({k: v for k, v in inputs.items() if k != 's_a'})
            if saturation not in _CHECKED:
                _CHECKED[saturation] = certify_design(design, vehicle, gains, erg.attitude_set)
            results = _CHECKED[saturation]
    if erg.certificate == 'proven' and design.proven is None:
        design = replace(design, proven=_proven_now(vehicle, gains, key))
    failed = (check_failures(results or {}, (erg.dsm,))
              if check and erg.certificate == 'sampled' else [])
    if failed:
        raise ConfigError(f'the offline design does not cover this vehicle (hash {key[:12]}): '
                          f'{"; ".join(failed)}; change the vehicle, the gains or '
                          f'erg.attitude_set')
    return design


def _solved(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, key: str,
            inputs: dict[str, float]) -> ErgDesign:
    """:func:`design_erg` now, or a :class:`ConfigError` where cvxpy is missing."""
    try:
        return design_erg(vehicle, gains, erg)
    except ImportError as exc:
        raise ConfigError(
            f'no shipped offline design matches these parameters (hash {key[:12]}, '
            f'{", ".join(f"{k}={v:g}" for k, v in inputs.items())}) and it cannot be solved '
            f'here ({exc.name or exc} is not installed): run "derg_design CONFIG --write" '
            f'where cvxpy is installed and ship config/{DESIGN_DIR}/') from None


def _proven_now(vehicle: VehicleParams, gains: ControlGains, key: str) -> np.ndarray:
    """The proven set's P solved now (:func:`proven_section`), or a :class:`ConfigError`
    where mpmath or cvxpy is missing."""
    try:
        return np.array(proven_section(vehicle, gains)['P'], dtype=float)
    except ImportError as exc:
        raise ConfigError(
            f'erg.certificate proven: no shipped design with a proven set matches these '
            f'parameters (hash {key[:12]}) and it cannot be proven here ({exc.name or exc} '
            f'is not installed): run "derg_design CONFIG --write" where mpmath and cvxpy '
            f'are installed') from None


def _shipped_cache(folder: Path | None) -> dict[str, tuple[Path, dict]]:
    """:func:`shipped_designs`, read once per folder and process."""
    key = str(folder)
    if key not in _SHIPPED:
        _SHIPPED[key] = shipped_designs(folder)
    return _SHIPPED[key]


def designed_governor(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, *,
                      agent_constraints: bool = False,
                      agents_are_cylinders: bool = True,
                      reference_filter: FilterParams | None = None) -> Governor:
    """The :class:`~derg_ros.core.governor_constants.Governor` of a configuration with its
    offline design (:func:`offline_design`: the shipped design whose inputs match, or
    solved where cvxpy is installed, then checked in the full loop; a design that fails
    the check is refused for the D-ERG, :class:`~derg_ros.core.checks.ConfigError`).
    ``reference_filter`` None is the D-ERG; ``nf`` sets the NF-only baseline's constant
    Delta to its ``nominal_speed`` where ``erg`` has none."""
    reference_filter = reference_filter or FilterParams()
    if reference_filter.name == 'nf' and erg.constant_delta is None:
        erg = replace(erg, constant_delta=reference_filter.nominal_speed)
    certified = reference_filter.name == 'derg' and erg.constant_delta is None
    return Governor(vehicle, gains, erg,
                    design=offline_design(vehicle, gains, erg, check=certified),
                    agent_constraints=agent_constraints,
                    agents_are_cylinders=agents_are_cylinders,
                    reference_filter=reference_filter)
