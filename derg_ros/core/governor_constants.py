"""The constants of one agent's governor: vehicle, PSC, tuning and the offline design.

:class:`Governor` bundles what section 6 designs offline with the parameters of Table 1;
:func:`governor_record` gives every constant the compiled step
(:func:`derg_ros.core.derg_step.governor_step_into`) reads, as a record read by name. A
configuration's governor with its shipped design is
:func:`derg_ros.design.store.designed_governor`.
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
    """Every constant the compiled step reads (:func:`governor_record`)."""

    def __post_init__(self) -> None:
        # a frozen dataclass sets its derived fields once, here
        object.__setattr__(self, 'controller', Controller(self.vehicle, self.gains))
        object.__setattr__(self, 'constants', governor_record(self))


DSM_TRAD_LYAP, DSM_OPT_LYAP, DSM_OPT_INV = 0, 1, 2
"""The saturation strategies as the kernel reads them: (47), (53) and (55)."""
DSM_CODES = {'trad_lyap': DSM_TRAD_LYAP, 'opt_lyap': DSM_OPT_LYAP, 'opt_inv': DSM_OPT_INV}
FILTER_CODES = {name: code for code, name in enumerate(FILTERS)}
"""The reference filters as the kernel reads them (``derg`` and ``nf`` are 0 and 1: both
run Algorithm 1, NF-only with its constant Delta)."""

GOVERNOR_FIELDS = (
    ('radius', np.float64, (), 'R_a, the vehicle radius [m]'),
    ('eta', np.float64, (), 'eta of the attraction field (25) [m]'),
    ('eta_psi', np.float64, (), 'eta_psi of the yaw field [rad]'),
    ('s_a', np.float64, (), "S_a, the agents' stale-data margin [m]"),
    ('dt', np.float64, (), "Algorithm 1's period [s]"),
    ('speed_max', np.float64, (), 'the reference speed cap [m/s] (inf: none)'),
    ('walls', np.float64, (4,), "the walls' tuning (navigation.tuning_vector)"),
    ('obstacles', np.float64, (4,), "the obstacles' tuning"),
    ('agents', np.float64, (4,), "the agents' tuning"),
    ('dsm', np.int64, (), 'the saturation strategy (DSM_TRAD_LYAP, DSM_OPT_LYAP, DSM_OPT_INV)'),
    ('kappa_s', np.float64, (), 'kappa_s of the saturation DSM'),
    ('gamma_min', np.float64, (), 'the smaller threshold of the strategy'),
    ('gamma_mean', np.float64, (), 'the mean of its two thresholds (55)'),
    ('gamma_agent', np.float64, (), 'Gamma_a of the agent DSM (64)'),
    ('position_gain', np.float64, (), 'the position-threshold gain of (58) and (61)'),
    ('p_block', np.float64, (2, 2), 'the position block of P (16)'),
    ('p_t', np.float64, (2, 2), 'P_T (48)'),
    ('bounds_on', np.bool_, (), 'whether the certified attitude set bounds the inner loop'),
    ('bounds', np.float64, (4,), "the attitude set's bounds (safety_margin.attitude_bounds)"),
    ('reserve', np.float64, (), 'the motor reserve of the attitude set'),
    ('proven_on', np.bool_, (), 'whether the DSMs rest on the proven 12-state set'),
    ('proven_p', np.float64, (12, 12), "that set's P (safety_margin.proven_level)"),
    ('need_u', np.bool_, (), 'whether the step needs the motor voltages'),
    ('constant_delta_on', np.bool_, (), 'whether Delta is a constant (the NF-only baseline)'),
    ('constant_delta', np.float64, (), 'that constant'),
    ('yaw_erg', np.bool_, (), 'whether the yaw is governed (56)'),
    ('kappa_yaw', np.float64, (), 'kappa of the yaw DSM (56)'),
    ('agent_constraints', np.bool_, (), 'whether the agent constraints (37) apply'),
    ('cylinder', np.bool_, (), 'whether agents are cylinders (else spheres)'),
    ('u_min', np.float64, (), "the motors' lowest voltage [V]"),
    ('u_max', np.float64, (), "the motors' highest voltage [V]"),
    ('psc', np.float64, (10,), "the PSC's constants (control.Controller.constants)"),
    ('mixer_inverse', np.float64, (4, 4), 'the inverse motor mixer'),
    ('filter', np.int64, (), 'the reference filter (FILTER_CODES)'),
    ('nominal_speed', np.float64, (), "the peers' nominal speed [m/s]"),
    ('cbf_gain', np.float64, (), 'gamma of the CBF-QP peers [1/s]'),
    ('accel_box', np.float64, (), 'the acceleration box of cbf_di and orca [m/s^2]'),
    ('cbf_lag', np.float64, (), "tau, cbf_di's reaction time [s]"),
)
"""Every constant the compiled step reads, by name: (name, type, shape, what it is)."""
GOVERNOR_RECORD = np.dtype([(name, kind, shape) for name, kind, shape, _ in GOVERNOR_FIELDS],
                           align=True)
"""The record of :func:`governor_record`: the kernels read ``c[0]['kappa_s']``."""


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


def governor_record(gov: Governor) -> np.ndarray:
    """Every constant the compiled governor step reads, as a one-row record array of
    :data:`GOVERNOR_RECORD` (the kernels read its fields by name)."""
    erg, design, vehicle = gov.erg, gov.design, gov.vehicle
    record = np.zeros(1, dtype=GOVERNOR_RECORD)
    c = record[0]
    c['radius'], c['eta'], c['eta_psi'], c['s_a'] = vehicle.radius, erg.eta, erg.eta_psi, \
        erg.s_a
    c['dt'] = erg.dt
    c['speed_max'] = erg.reference_speed_max if erg.speed_capped else np.inf
    for name, tuning in (('walls', erg.walls), ('obstacles', erg.obstacles),
                         ('agents', erg.agents)):
        c[name] = tuning_vector(tuning)
    c['dsm'], c['kappa_s'] = DSM_CODES[erg.dsm], erg.kappa_s
    gamma = {'trad_lyap': design.gamma_trad, 'opt_lyap': design.gamma_opt_lyap,
             'opt_inv': design.gamma_opt_inv}[erg.dsm]
    c['gamma_min'], c['gamma_mean'] = min(gamma), 0.5 * (gamma[0] + gamma[1])
    c['gamma_agent'], c['position_gain'] = design.gamma_agent, design.position_gain
    c['p_block'] = design.p[::3, ::3]
    c['p_t'] = np.asarray(design.p_t)
    bounds = erg.attitude_set
    if erg.certificate == 'proven':
        if design.proven is None:
            raise ValueError('erg.certificate proven needs a design with its proven set')
        c['proven_on'], c['proven_p'], bounds = True, design.proven, None
    if bounds is not None:
        c['bounds_on'] = True
        c['bounds'] = attitude_bounds(bounds)
        c['reserve'] = bounds.motor_reserve
    c['need_u'] = erg.dsm == 'opt_inv' or erg.yaw_erg or bounds is not None
    if erg.constant_delta is not None:
        c['constant_delta_on'], c['constant_delta'] = True, erg.constant_delta
    c['yaw_erg'], c['kappa_yaw'] = erg.yaw_erg, erg.kappa_s_yaw
    c['agent_constraints'] = gov.agent_constraints
    c['cylinder'] = gov.agents_are_cylinders
    c['u_min'], c['u_max'] = vehicle.motor_voltage_min, vehicle.motor_voltage_max
    c['psc'] = gov.controller.constants
    c['mixer_inverse'] = gov.controller.mixer_inverse
    flt = gov.reference_filter
    c['filter'], c['nominal_speed'] = FILTER_CODES[flt.name], flt.nominal_speed
    c['cbf_gain'], c['cbf_lag'] = flt.cbf_gain, flt.cbf_lag
    c['accel_box'] = acceleration_box(vehicle)
    return record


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
    if erg.attitude_set is None and erg.certificate == 'sampled':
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
