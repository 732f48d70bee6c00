"""The constants of one agent's governor: vehicle, PSC, tuning and the offline design.

:class:`Governor` bundles what section 6 designs offline with the parameters of Table 1;
:func:`governor_vector` lays every constant out in the flat vector the compiled step
(:func:`derg_ros.core.governor.governor_step_into`) reads. A configuration's governor with
its shipped design is :func:`derg_ros.design.store.designed_governor`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from derg_ros.core.control import Controller
from derg_ros.core.navigation import tuning_vector
from derg_ros.core.params import (
    FILTERS,
    ControlGains,
    ErgDesign,
    ErgParams,
    FilterParams,
    VehicleParams,
)
from derg_ros.core.safety_margin import attitude_bounds


@dataclass(frozen=True)
class Governor:
    """Constants of one agent's governor: vehicle, PSC, tuning and the offline design.

    Nothing is solved here: the design comes in (:func:`designed_governor` loads the
    shipped one, or solves it offline); the PSC's constants and the compiled step's constant
    vector are derived from the fields.
    """

    vehicle: VehicleParams
    gains: ControlGains
    erg: ErgParams
    design: ErgDesign = field(kw_only=True)
    """P, P_T and the thresholds of section 6 for these vehicle, gains and tuning."""
    agent_constraints: bool = False
    """Enforce (37)-(38) and (64); true in swarm scenarios."""
    agents_are_cylinders: bool = True
    """Agents as vertical cylinders (Figs. 11-13) or spheres (Table 2)."""
    reference_filter: FilterParams = field(default_factory=FilterParams, kw_only=True)
    """The reference filter the step runs: the D-ERG, NF-only or a peer of
    :mod:`derg_ros.core.peers` (:data:`~derg_ros.core.params.FILTERS`)."""
    controller: Controller = field(init=False, repr=False, compare=False)
    """The PSC (12)-(15) of ``vehicle`` and ``gains``."""
    constants: np.ndarray = field(init=False, repr=False, compare=False)
    """Every constant the compiled step reads (:func:`governor_vector`)."""

    def __post_init__(self) -> None:
        # a frozen dataclass sets its derived fields once, here
        object.__setattr__(self, 'controller', Controller(self.vehicle, self.gains))
        object.__setattr__(self, 'constants', governor_vector(self))


G_RADIUS, G_ETA, G_ETA_PSI, G_S_A, G_DT, G_SPEED_MAX = 0, 1, 2, 3, 4, 5
G_WALLS, G_OBSTACLES, G_AGENTS = 6, 10, 14
G_DSM, G_KAPPA_S, G_GAMMA_MIN, G_GAMMA_MEAN, G_GAMMA_AGENT, G_POSITION_GAIN = \
    18, 19, 20, 21, 22, 23
G_P_BLOCK, G_P_T = 24, 28
G_BOUNDS_ON, G_BOUNDS, G_RESERVE, G_NEED_U = 32, 33, 37, 38
G_CONSTANT_DELTA_ON, G_CONSTANT_DELTA, G_YAW_ERG, G_KAPPA_YAW = 39, 40, 41, 42
G_AGENT_CONSTRAINTS, G_CYLINDER, G_U_MIN, G_U_MAX = 43, 44, 45, 46
G_PSC, G_MIXER_INVERSE = 47, 57
G_FILTER, G_NOMINAL_SPEED, G_CBF_GAIN, G_ACCEL_BOX, G_CBF_LAG, G_SIZE = 73, 74, 75, 76, 77, 78
"""Layout of :func:`governor_vector` (a tuning takes 4 slots, a 2x2 block 4, the PSC's
constants 10, the inverse mixer 16; then the filter's code and the peers' constants of
:class:`~derg_ros.core.params.FilterParams`)."""
FILTER_CODES = {name: code for code, name in enumerate(FILTERS)}
"""The reference filters as the kernel reads them (``derg`` and ``nf`` are 0 and 1: both
run Algorithm 1, NF-only with its constant Delta)."""
DSM_CODES = {'trad_lyap': 0, 'opt_lyap': 1, 'opt_inv': 2}
"""The saturation strategies as the kernel reads them."""


def acceleration_box(vehicle: VehicleParams) -> float:
    """a_b [m/s^2]: the half-width of the largest cube |a_x|, |a_y|, |a_z| <= a_b of
    outer-loop commands a = K_P (p^v - p) - K_D dp/dt (12) whose thrust
    ||T^d|| = m ||a + g e3|| stays within T_max. Its worst corner (a_b, a_b, a_b) gives
    3 a_b^2 + 2 g a_b + g^2 = (T_max / m)^2, so
    a_b = (sqrt(3 (T_max / m)^2 - 2 g^2) - g) / 3 (5.38 m/s^2 for the Crazyflie; a_b < g,
    so the thrust also stays positive): the second-order CBF's input bound and braking rate
    (:mod:`derg_ros.core.peers.cbf_di`)."""
    g, top = vehicle.gravity, vehicle.thrust_max / vehicle.mass
    return (np.sqrt(3.0 * top * top - 2.0 * g * g) - g) / 3.0


def attitude_lag(vehicle: VehicleParams, gains: ControlGains) -> float:
    """tau [s]: the slowest time constant of the attitude loop (15) about the roll and
    pitch axes, by which the thrust's direction, and so the acceleration, lags a new
    command. Linearised about hover each axis is J theta'' = -k_omega theta' - k_R theta,
    with poles s = (-k_omega +- sqrt(k_omega^2 - 4 J k_R)) / (2 J); tau = -1 / (the slower
    pole's real part) (0.181 s for the Crazyflie: overdamped, poles -5.5 and -52 1/s
    about roll). cbf_di's reaction time (``--cbf-lag attitude``)."""
    slowest = 0.0
    for k in range(2):
        j, k_r, k_w = vehicle.inertia[k], gains.k_r[k], gains.k_omega[k]
        disc = k_w * k_w - 4.0 * j * k_r
        real = (-k_w + np.sqrt(disc)) / (2.0 * j) if disc >= 0.0 else -k_w / (2.0 * j)
        slowest = max(slowest, -1.0 / real)
    return float(slowest)


def governor_vector(gov: Governor) -> np.ndarray:
    """Every constant the compiled governor step reads, in the ``G_*`` layout."""
    erg, design, vehicle = gov.erg, gov.design, gov.vehicle
    c = np.zeros(G_SIZE)
    c[G_RADIUS], c[G_ETA], c[G_ETA_PSI], c[G_S_A] = vehicle.radius, erg.eta, erg.eta_psi, \
        erg.s_a
    c[G_DT] = erg.dt
    c[G_SPEED_MAX] = erg.reference_speed_max if erg.speed_capped else np.inf
    for offset, tuning in ((G_WALLS, erg.walls), (G_OBSTACLES, erg.obstacles),
                           (G_AGENTS, erg.agents)):
        c[offset:offset + 4] = tuning_vector(tuning)
    c[G_DSM], c[G_KAPPA_S] = DSM_CODES[erg.dsm], erg.kappa_s
    gamma = {'trad_lyap': design.gamma_trad, 'opt_lyap': design.gamma_opt_lyap,
             'opt_inv': design.gamma_opt_inv}[erg.dsm]
    c[G_GAMMA_MIN], c[G_GAMMA_MEAN] = min(gamma), 0.5 * (gamma[0] + gamma[1])
    c[G_GAMMA_AGENT], c[G_POSITION_GAIN] = design.gamma_agent, design.position_gain
    c[G_P_BLOCK:G_P_BLOCK + 4] = design.p[::3, ::3].ravel()
    c[G_P_T:G_P_T + 4] = np.asarray(design.p_t).ravel()
    bounds = erg.attitude_set
    if bounds is not None:
        c[G_BOUNDS_ON] = 1.0
        c[G_BOUNDS:G_BOUNDS + 4] = attitude_bounds(bounds)
        c[G_RESERVE] = bounds.motor_reserve
    c[G_NEED_U] = float(erg.dsm == 'opt_inv' or erg.yaw_erg or bounds is not None)
    if erg.constant_delta is not None:
        c[G_CONSTANT_DELTA_ON], c[G_CONSTANT_DELTA] = 1.0, erg.constant_delta
    c[G_YAW_ERG], c[G_KAPPA_YAW] = float(erg.yaw_erg), erg.kappa_s_yaw
    c[G_AGENT_CONSTRAINTS] = float(gov.agent_constraints)
    c[G_CYLINDER] = float(gov.agents_are_cylinders)
    c[G_U_MIN], c[G_U_MAX] = vehicle.motor_voltage_min, vehicle.motor_voltage_max
    c[G_PSC:G_PSC + 10] = gov.controller.constants
    c[G_MIXER_INVERSE:G_MIXER_INVERSE + 16] = gov.controller.mixer_inverse.ravel()
    flt = gov.reference_filter
    c[G_FILTER], c[G_NOMINAL_SPEED] = FILTER_CODES[flt.name], flt.nominal_speed
    c[G_CBF_GAIN], c[G_CBF_LAG] = flt.cbf_gain, flt.cbf_lag
    c[G_ACCEL_BOX] = acceleration_box(vehicle)
    return c


def certificate_exceptions(*, erg: ErgParams, reference_filter: FilterParams | None = None,
                           governor_on: bool = True) -> list[str]:
    """The settings that take a run outside the certificate (docs/certificate_holes.md):
    the motor-limit guarantee covers the D-ERG with the yaw ERG (56) and the certified
    attitude set; without them the saturation DSM does not bound the torques a yaw step
    or an attitude error asks for. NF-only and the peers claim no motor guarantee, and
    v = r none at all. Empty when the run is inside it."""
    out = []
    if not governor_on:
        out.append('no governor (v = r)')
    name = (reference_filter or FilterParams()).name
    if name != 'derg':
        out.append(f'filter {name} (no motor-limit certificate)')
    elif erg.constant_delta is not None:
        out.append(f'constant Delta = {erg.constant_delta:g} (NF-only)')
    if not erg.yaw_erg:
        out.append('erg.yaw_erg false (psi^v = psi^r: yaw steps are not governed by (56))')
    if erg.attitude_set is None:
        out.append("erg.attitude_set off (the paper's DSMs alone: the attitude and yaw "
                   'torques are not bounded)')
    return out


def certificate_warning(what: str, **settings) -> str | None:
    """One warning line naming every setting of :func:`certificate_exceptions`
    (``settings``: its keywords) for ``what`` (a scenario or node), or None."""
    found = certificate_exceptions(**settings)
    if not found:
        return None
    return (f'{what}: outside the certificate, no motor-limit guarantee: '
            + '; '.join(found))
