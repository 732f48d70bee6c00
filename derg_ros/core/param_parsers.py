"""The parameter records of :mod:`derg_ros.core.params` from the mappings of a vehicle or
scenario file (already read): each value checked, a refusal naming its field's path."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from derg_ros.core.checks import (
    ConfigError,
    check_float,
    read_bool,
    read_choice,
    read_float,
    read_vector,
)
from derg_ros.core.params import (
    CERTIFICATES,
    DSM_STRATEGIES,
    ERG_BOUNDS,
    TUNING_BOUNDS,
    AttitudeSet,
    ConstraintTuning,
    ControlGains,
    ErgParams,
    VehicleParams,
)


def parse_vehicle(data: Any, path: str = 'vehicle') -> VehicleParams:
    """Validate the ``vehicle`` mapping."""
    u_min = read_float(data, 'motor_voltage_min', path, ge=0.0)
    u_max = read_float(data, 'motor_voltage_max', path, gt=0.0)
    if not u_min < u_max:
        raise ConfigError(f'{path}.motor_voltage_min: must be < motor_voltage_max '
                          f'({u_max}), got {u_min}')
    params = VehicleParams(
        mass=read_float(data, 'mass', path, gt=0.0),
        inertia=read_vector(data, 'inertia', path, gt=0.0),
        thrust_constant=read_float(data, 'thrust_constant', path, gt=0.0),
        torque_constant=read_float(data, 'torque_constant', path, gt=0.0),
        arm_length=read_float(data, 'arm_length', path, gt=0.0),
        radius=read_float(data, 'radius', path, gt=0.0),
        motor_voltage_min=u_min,
        motor_voltage_max=u_max,
        gravity=read_float(data, 'gravity', path, gt=0.0, default=9.81),
    )
    if not params.motor_voltage_min < params.hover_voltage < params.motor_voltage_max:
        raise ConfigError(f'{path}: hover voltage {params.hover_voltage:.3f} V is outside '
                          f'[motor_voltage_min, motor_voltage_max]; the vehicle cannot hover')
    return params


def parse_gains(data: Any, path: str = 'control') -> ControlGains:
    """Validate the ``control`` mapping."""
    return ControlGains(
        k_p=read_float(data, 'k_p', path, gt=0.0),
        k_d=read_float(data, 'k_d', path, gt=0.0),
        k_r=read_vector(data, 'k_r', path, gt=0.0),
        k_omega=read_vector(data, 'k_omega', path, gt=0.0),
    )


def parse_tuning(data: Any, path: str, default: ConstraintTuning) -> ConstraintTuning:
    """Validate one constraint family's mapping (kappa, zeta, delta in (0, zeta), alpha),
    the fields it leaves out taken from ``default``."""
    if data is None:
        return default
    zeta = read_float(data, 'zeta', path, **TUNING_BOUNDS['zeta'], default=default.zeta)
    delta = read_float(data, 'delta', path, **TUNING_BOUNDS['delta'], default=default.delta)
    if not delta < zeta:
        raise ConfigError(f'{path}.delta: must be < zeta ({zeta}), got {delta}')
    return ConstraintTuning(
        kappa=read_float(data, 'kappa', path, **TUNING_BOUNDS['kappa'], default=default.kappa),
        zeta=zeta, delta=delta,
        alpha=read_float(data, 'alpha', path, **TUNING_BOUNDS['alpha'], default=default.alpha),
    )


def parse_erg(data: Any, path: str = 'erg', *, dsm: str | None = None,
              yaw_erg: bool | None = None) -> ErgParams:
    """Validate the ``erg`` mapping. ``dsm`` and ``yaw_erg`` override the file when given.

    ``kappa_s`` may be a number or a mapping from strategy to number, so that one scenario
    carries the paper's gain for each of the three strategies.
    """
    base = ErgParams()
    if dsm is None:
        dsm = read_choice(data, 'dsm', DSM_STRATEGIES, path, default=base.dsm)
    elif dsm not in DSM_STRATEGIES:
        raise ConfigError(f'--dsm: expected one of {list(DSM_STRATEGIES)}, got {dsm!r}')
    kappa_node = data.get('kappa_s', base.kappa_s) if isinstance(data, dict) else base.kappa_s
    if isinstance(kappa_node, dict):
        kappa_s = read_float(kappa_node, dsm, f'{path}.kappa_s', **ERG_BOUNDS['kappa_s'])
    else:
        kappa_s = check_float(kappa_node, f'{path}.kappa_s', **ERG_BOUNDS['kappa_s'])
    if yaw_erg is None:
        yaw_erg = read_bool(data, 'yaw_erg', path, default=base.yaw_erg)
    return ErgParams(
        dsm=dsm,
        kappa_s=kappa_s,
        epsilon=read_float(data, 'epsilon', path, **ERG_BOUNDS['epsilon'],
                           default=base.epsilon),
        delta_alpha=read_float(data, 'delta_alpha', path, **ERG_BOUNDS['delta_alpha'],
                               default=base.delta_alpha),
        yaw_erg=yaw_erg,
        kappa_s_yaw=read_float(data, 'kappa_s_yaw', path, **ERG_BOUNDS['kappa_s_yaw'],
                               default=base.kappa_s_yaw),
        eta=read_float(data, 'eta', path, **ERG_BOUNDS['eta'], default=base.eta),
        eta_psi=read_float(data, 'eta_psi', path, **ERG_BOUNDS['eta_psi'],
                           default=base.eta_psi),
        walls=parse_tuning(data.get('walls') if isinstance(data, dict) else None,
                            f'{path}.walls', base.walls),
        obstacles=parse_tuning(data.get('obstacles') if isinstance(data, dict) else None,
                                f'{path}.obstacles', base.obstacles),
        agents=parse_tuning(data.get('agents') if isinstance(data, dict) else None,
                             f'{path}.agents', base.agents),
        s_a=read_float(data, 's_a', path, **ERG_BOUNDS['s_a'], default=base.s_a),
        dt=read_float(data, 'dt', path, **ERG_BOUNDS['dt'], default=base.dt),
        reference_speed_max=read_float(data, 'reference_speed_max', path,
                                       **ERG_BOUNDS['reference_speed_max'],
                                       default=base.reference_speed_max),
        constant_delta=(None if not isinstance(data, dict) or data.get('constant_delta') is None
                        else read_float(data, 'constant_delta', path, gt=0.0)),
        attitude_set=parse_attitude_set(data, f'{path}.attitude_set', base.attitude_set),
        certificate=read_choice(data, 'certificate', CERTIFICATES, path,
                                default=base.certificate),
    )


def parse_attitude_set(data: Any, path: str, default: AttitudeSet | None
                       ) -> AttitudeSet | None:
    """``attitude_set``: a mapping of positive bounds (the fields it leaves out from
    ``default``), or ``false`` for the paper's saturation and yaw DSMs alone."""
    node = data.get('attitude_set', True) if isinstance(data, dict) else True
    if node is False:
        return None
    base = default or AttitudeSet()
    if node is True or node is None:
        return base
    if not isinstance(node, dict):
        raise ConfigError(f'{path}: expected a mapping of bounds or false, got {node!r}')
    unknown = sorted(set(node) - {f.name for f in fields(AttitudeSet)})
    if unknown:
        raise ConfigError(f'{path}: unknown field(s) {unknown}; expected '
                          f'{[f.name for f in fields(AttitudeSet)]}')
    return AttitudeSet(
        tilt_error=read_float(node, 'tilt_error', path, gt=0.0, lt=math.pi / 2,
                              default=base.tilt_error),
        tilt_rate=read_float(node, 'tilt_rate', path, gt=0.0, default=base.tilt_rate),
        yaw_error=read_float(node, 'yaw_error', path, gt=0.0, le=math.pi,
                             default=base.yaw_error),
        yaw_rate=read_float(node, 'yaw_rate', path, gt=0.0, default=base.yaw_rate),
        motor_reserve=read_float(node, 'motor_reserve', path, ge=0.0, lt=1.0,
                                 default=base.motor_reserve))
