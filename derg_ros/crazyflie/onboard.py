"""What a Crazyflie must carry on board for the certificate, and what the bridge reads back.

- **The controller.** The certificate holds for the pre-stabilizing controller (12)-(15)
  with the design's gains and vehicle model. On a real Crazyflie that is an out-of-tree
  controller exposing the parameter group ``dergPsc`` (:data:`PSC_PARAMS`); the bridge
  reads each one back through cflib and refuses to fly a drone whose values differ from
  the design (:func:`gain_mismatches`).
- **The state it logs.** One log block at the radio's rate, ``stateEstimateZ``
  (:data:`STATE_LOG`): position [mm], velocity [mm/s] (world), the compressed quaternion and
  the body rates [mrad/s], 22 bytes, one packet; one at :data:`STATUS_RATE`:
  battery and supervisor state (:data:`STATUS_LOG`). :func:`log_values` is what a
  firmware (and the virtual Crazyflie) puts in them, :func:`state_of_log` the 12-state x
  the bridge makes of them; the two are each other's inverse to the log's resolution.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from derg_ros.core.model import ATT, OMEGA, POS, VEL, rotation_matrix
from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.core.rotation import euler_from_quaternion, quaternion_from_euler
from derg_ros.crazyflie.crtp import quat_compress, quat_decompress

STATE_LOG = (('stateEstimateZ.x', 'int16_t'), ('stateEstimateZ.y', 'int16_t'),
             ('stateEstimateZ.z', 'int16_t'), ('stateEstimateZ.vx', 'int16_t'),
             ('stateEstimateZ.vy', 'int16_t'), ('stateEstimateZ.vz', 'int16_t'),
             ('stateEstimateZ.quat', 'uint32_t'), ('stateEstimateZ.rateRoll', 'int16_t'),
             ('stateEstimateZ.ratePitch', 'int16_t'), ('stateEstimateZ.rateYaw', 'int16_t'))
"""The state block: (name, type) in packet order; 22 bytes."""
STATUS_LOG = (('pm.vbat', 'float'), ('pm.state', 'int8_t'), ('supervisor.info', 'uint16_t'))
"""The status block: battery voltage [V], the power manager's state (0 battery, 1 charging,
2 charged, 3 low power, 4 shut down) and the supervisor's bits."""
STATUS_RATE = 10.0
"""[Hz] The status block's rate."""
MM, MRAD = 1e-3, 1e-3
INT16 = 32767


def _int16(value: float) -> int:
    """A value rounded to int16 (saturated, as the firmware's cast of a float past range is
    undefined and the estimate never gets there in a room)."""
    return max(-INT16, min(INT16, int(round(value))))


def log_values(x: np.ndarray) -> dict[str, float]:
    """The :data:`STATE_LOG` values of a 12-state x (:mod:`derg_ros.core.model`'s layout):
    millimetres and mm/s, the firmware's 32-bit quaternion, mrad/s."""
    p, v, w = x[POS], x[VEL], x[OMEGA]
    q = quaternion_from_euler(*(float(a) for a in x[ATT]))
    out = {f'stateEstimateZ.{c}': _int16(p[k] / MM) for k, c in enumerate('xyz')}
    out.update({f'stateEstimateZ.v{c}': _int16(v[k] / MM) for k, c in enumerate('xyz')})
    out['stateEstimateZ.quat'] = quat_compress(q)
    out.update({f'stateEstimateZ.rate{a}': _int16(w[k] / MRAD)
                for k, a in enumerate(('Roll', 'Pitch', 'Yaw'))})
    return out


def state_of_log(values: Mapping[str, float]) -> np.ndarray:
    """The 12-state x of one state block's :data:`STATE_LOG` values (metres, m/s in the
    world frame, roll-pitch-yaw, body rates in rad/s); ValueError if a value is missing or
    not finite."""
    try:
        raw = [float(values[name]) for name, _ in STATE_LOG]
    except KeyError as exc:
        raise ValueError(f'state block without {exc.args[0]}') from None
    if not all(math.isfinite(r) for r in raw):
        raise ValueError(f'state block with a non-finite value: {raw}')
    x = np.empty(12)
    x[POS] = np.array(raw[0:3]) * MM
    x[VEL] = np.array(raw[3:6]) * MM
    x[ATT] = euler_from_quaternion(*quat_decompress(int(raw[6])))
    x[OMEGA] = np.array(raw[7:10]) * MRAD
    return x


def body_velocity(x: np.ndarray) -> np.ndarray:
    """Velocity of 12-state x in the body frame [m/s] (R^T p_dot)."""
    return rotation_matrix(x[ATT]).T @ x[VEL]


PSC_GROUP = 'dergPsc'
PSC_PARAMS = tuple(f'{PSC_GROUP}.{n}' for n in ('kp', 'kd', 'kRx', 'kRy', 'kRz', 'kWx', 'kWy',
                                                   'kWz', 'mass', 'kT'))
"""The ``dergPsc`` parameters, in the order of :func:`psc_parameters`."""


def psc_parameters(vehicle: VehicleParams, gains: ControlGains) -> dict[str, float]:
    """The ``dergPsc`` parameters an on-board PSC (12)-(15) must hold for the design
    (name -> value, SI units): k_p [1/s^2], k_d [1/s], diag(K_R) [N m/rad], diag(K_omega)
    [N m s/rad], the mass [kg] and the thrust constant K_T [N/V^2] of the motor map (6)."""
    values = (gains.k_p, gains.k_d, *gains.k_r, *gains.k_omega, vehicle.mass,
              vehicle.thrust_constant)
    return {name: float(v) for name, v in zip(PSC_PARAMS, values, strict=True)}


def gain_mismatches(on_board: Mapping[str, str | float | None], vehicle: VehicleParams,
                    gains: ControlGains) -> list[str]:
    """One line per ``dergPsc`` parameter whose value on the drone (``on_board``: name ->
    value as cflib reads it; None or absent: the drone has no such parameter) is not the
    design's, as float32 (the firmware's type) rounds it; empty when all match."""
    out = []
    for name, want in psc_parameters(vehicle, gains).items():
        got = on_board.get(name)
        if got is None:
            out.append(f'{name}: not on the drone (design {want:.6g})')
            continue
        try:
            value = float(got)
        except ValueError:
            out.append(f'{name}: {got!r} is not a number (design {want:.6g})')
            continue
        if np.float32(value) != np.float32(want):
            out.append(f'{name}: {value:.6g} on the drone, {want:.6g} in the design')
    return out
