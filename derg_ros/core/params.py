"""The typed, validated records of a configuration: the vehicle, the controller gains, the
ERG tuning, the certified attitude set, the reference filter, and the offline design.

Each record's ``parse_*`` builds it from a mapping (a YAML node), checking every field with
:mod:`derg_ros.core.checks`, which raise :class:`~derg_ros.core.checks.ConfigError` naming
the offending field (for example ``vehicle.mass: must be > 0, got -1.0``) instead of letting
a bad value travel into numpy. Reading the files is :mod:`derg_ros.config`'s;
:class:`ErgDesign` is made by :mod:`derg_ros.design` and passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from derg_ros.core.checks import (
    ConfigError,
    check_float,
    read_bool,
    read_choice,
    read_float,
    read_vector,
)

DSM_STRATEGIES = ('trad_lyap', 'opt_lyap', 'opt_inv')
OBSTACLE_SHAPES = ('sphere', 'cylinder')


# ----------------------------------------------------------------------------- vehicle


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one quadrotor (paper section 8.1)."""

    mass: float
    """m [kg]."""
    inertia: np.ndarray
    """diag(J) [kg m^2; body frame], shape (3,)."""
    thrust_constant: float
    """K_T [N/V^2]."""
    torque_constant: float
    """K_tau [N m/V^2]."""
    arm_length: float
    """d [m]."""
    radius: float
    """R_a [m]."""
    motor_voltage_min: float
    """U_min [V]."""
    motor_voltage_max: float
    """U_max [V]."""
    gravity: float = 9.81
    """g [m/s^2]."""

    @property
    def thrust_min(self) -> float:
        """T_min = 4 K_T U_min^2 [N]."""
        return 4.0 * self.thrust_constant * self.motor_voltage_min ** 2

    @property
    def thrust_max(self) -> float:
        """T_max = 4 K_T U_max^2 [N] (0.588 N for the Crazyflie; the paper rounds to 0.59)."""
        return 4.0 * self.thrust_constant * self.motor_voltage_max ** 2

    @property
    def hover_voltage(self) -> float:
        """U_h = sqrt(m g / (4 K_T)) [V], section 4.2.1."""
        return math.sqrt(self.mass * self.gravity / (4.0 * self.thrust_constant))


@dataclass(frozen=True)
class ControlGains:
    """Gains of the inner-outer loop pre-stabilizing controller, eqs. (12)-(15)."""

    k_p: float
    """K_P = k_p I [1/s^2]."""
    k_d: float
    """K_D = k_d I [1/s]."""
    k_r: np.ndarray
    """diag(K_R) [N m/rad], shape (3,)."""
    k_omega: np.ndarray
    """diag(K_omega) [N m s/rad], shape (3,)."""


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


@dataclass(frozen=True)
class ConstraintTuning:
    """Tuning of one constraint family: DSM gain kappa, influence zeta, margin delta, alpha."""

    kappa: float
    """kappa [1/s per unit of V], eqs. (58), (61), (64)."""
    zeta: float
    """Influence margin zeta [m], eqs. (29)-(36)."""
    delta: float
    """Static safety margin delta in (0, zeta) [m]."""
    alpha: float = 0.0
    """Circulation gain alpha >= 0, eqs. (32), (36)."""


@dataclass(frozen=True)
class AttitudeSet:
    """Bounds on the inner-loop state in the certified saturation set (docs/certificate_holes.md).

    The thresholds (46), (52), (54) bound the commanded thrust of the outer loop (18)-(19)
    only; the torques that an attitude or yaw error still asks for are left out, and the
    LMI (50) assumes the tilt error stays below Delta alpha. The saturation and yaw DSMs
    (55)-(56) therefore also stop the reference as the state nears these bounds; the set
    they define together was checked with the full 12-state closed loop
    (:func:`derg_ros.design.verification.certify_saturation_set`)."""

    tilt_error: float = 0.349
    """Angle between body z and the PSC's z_B^d [rad]."""
    tilt_rate: float = 2.0
    """||(omega_x, omega_y)|| [rad/s; body]."""
    yaw_error: float = 0.17
    """|psi - psi^v| wrapped to [-pi, pi] [rad]."""
    yaw_rate: float = 0.3
    """|omega_z| [rad/s; body]."""
    motor_reserve: float = 0.05
    """Motor margin (55) the set keeps in reserve (fraction of (U_max - U_min) / 2)."""


@dataclass(frozen=True)
class ErgParams:
    """Tuning of the navigation layer (section 7, Algorithm 1)."""

    dsm: str = 'opt_inv'
    """Saturation DSM strategy: trad_lyap (47), opt_lyap (53) or opt_inv (55)."""
    kappa_s: float = 1.8
    """kappa_s of the chosen saturation DSM."""
    epsilon: float = 0.5
    """epsilon in (0, 1) of the Lyapunov matrix P, eq. (17)."""
    delta_alpha: float = 0.349
    """Largest attitude error Delta alpha [rad] in the LMI (50)."""
    yaw_erg: bool = True
    """Govern the yaw reference with the DSM (56); otherwise psi^v = psi^r."""
    kappa_s_yaw: float = 1.8
    """kappa_{s,psi} of (56) [rad/s]."""
    eta: float = 0.05
    """Smoothing radius eta of the position attraction (27) [m]."""
    eta_psi: float = 0.05
    """Smoothing radius eta_psi of the yaw attraction (27) [rad]."""
    walls: ConstraintTuning = field(default_factory=lambda: ConstraintTuning(1.5, 1.0, 0.01))
    obstacles: ConstraintTuning = field(
        default_factory=lambda: ConstraintTuning(20.0, 1.0, 0.01, 0.0))
    agents: ConstraintTuning = field(
        default_factory=lambda: ConstraintTuning(20.0, 1.0, 0.01, 0.0))
    s_a: float = 0.8
    """Maximum position error radius S_a [m], eqs. (37)-(38)."""
    dt: float = 0.002
    """Governor period [s] (forward Euler, Algorithm 1 line 36)."""
    reference_speed_max: float = 3.0
    """Cap on ||dp^v/dt|| [m/s] of the D-ERG, enforced by scaling the step (a safety option
    of ours, not the paper's); neighbours rely on it to bound how far a stale shared point
    can have moved (stale-data margin). Not applied to the NF-only baseline."""
    constant_delta: float | None = None
    """NF-only baseline of section 8.5: Delta is this constant and no DSM is computed."""

    @property
    def speed_capped(self) -> bool:
        """Whether the governor caps ||dp^v/dt|| at :attr:`reference_speed_max`: the D-ERG
        does, the NF-only baseline (the paper's constant Delta, unscaled) does not."""
        return self.constant_delta is None

    @property
    def speed_bound(self) -> float:
        """The reference speed [m/s] that neighbours' stale-data margins and the
        plausibility guards assume: the cap for the D-ERG; for the NF-only baseline
        max(cap, Delta), its free-flight speed (|rho| <= 1 away from every constraint;
        the baseline claims no safety)."""
        if self.speed_capped:
            return self.reference_speed_max
        return max(self.reference_speed_max, float(self.constant_delta))
    attitude_set: AttitudeSet | None = field(default_factory=AttitudeSet)
    """Inner-loop bounds of the certified saturation set; None: the paper's DSMs alone."""


FILTERS = ('derg', 'nf', 'cbf_si', 'bvc', 'cbf_di', 'orca')
"""The reference filters an agent can run (``--filter``, the ``filter`` parameter): the
D-ERG (Algorithm 1), its navigation field without a governor (NF-only, section 8.5), and
the peers of :mod:`derg_ros.core.peers`: the single-integrator CBF-QP, Buffered Voronoi Cells,
the second-order CBF-QP on the double-integrator model and ORCA (planar scenarios only,
through RVO2 in Python: docs/peers.md). New filters are appended: the kernel's codes are
their indices."""
PEERS = FILTERS[2:]
"""The filters that are not the paper's (:mod:`derg_ros.core.peers`)."""


@dataclass(frozen=True)
class FilterParams:
    """Which reference filter maps (x, v, r, world, neighbours) to the next v, and the
    peers' own constants (docs/peers.md). The D-ERG and NF-only are tuned by
    :class:`ErgParams`; a peer reads R_a, S_a, the static margins delta, the speed cap and
    the PSC from there too, so that every filter sees the same geometry."""

    name: str = 'derg'
    """One of :data:`FILTERS`."""
    nominal_speed: float = 2.8
    """Speed [m/s] of the peers' nominal reference velocity u_nom = this x the attraction
    (27) towards the goal: the NF-only baseline's free-flight speed (Delta = 2.8 of 1a)."""
    cbf_gain: float = 5.0
    """gamma [1/s] of the class-K function alpha(h) = gamma h in the CBF condition
    dh/dt >= -gamma h (cbf_si, cbf_di)."""
    cbf_lag: float = 0.0
    """tau [s]: the reaction time in cbf_di's braking barriers (0: Wang et al.'s barrier;
    :func:`~derg_ros.core.governor_constants.attitude_lag` gives the attitude loop's)."""

    def __post_init__(self) -> None:
        if self.name not in FILTERS:
            raise ConfigError(f'filter: {self.name!r} is not one of {", ".join(FILTERS)}')
        for name in ('nominal_speed', 'cbf_gain'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'filter.{name}: expected a positive number, got {value!r}')
        if not (math.isfinite(self.cbf_lag) and self.cbf_lag >= 0.0):
            raise ConfigError(f'filter.cbf_lag: expected a number >= 0 [s], got '
                              f'{self.cbf_lag!r}')

    @property
    def shares_positions(self) -> bool:
        """Whether the agents share their positions p (BVC, as the Crazyflie firmware
        does; the second-order CBF, ORCA) rather than their applied references p^v."""
        return self.name in ('bvc', 'cbf_di', 'orca')

    @property
    def shares_velocities(self) -> bool:
        """Whether the agents also share their velocities dp/dt [m/s; world] (the
        second-order CBF's relative velocities, ORCA's velocity obstacles)."""
        return self.name in ('cbf_di', 'orca')

    def worst_case_s_a(self, s_a: float) -> float:
        """S_a [m] between a shared point and the reference it stands for, as the
        receivers take it ((38), Remark 1): 0 for a peer that uses the neighbours'
        positions themselves (:attr:`shares_positions`; its receivers range from their own
        position), else the D-ERG's ``s_a``."""
        return 0.0 if self.shares_positions else s_a

    @property
    def compiled(self) -> bool:
        """Whether the compiled step runs this filter (all but ORCA, which calls RVO2 from
        Python: :mod:`derg_ros.core.peers.orca`)."""
        return self.name != 'orca'


TUNING_BOUNDS: dict[str, dict[str, float]] = {
    'kappa': {'gt': 0.0}, 'zeta': {'gt': 0.0}, 'delta': {'gt': 0.0}, 'alpha': {'ge': 0.0}}
"""The bounds (``gt``, ``ge``, ``lt``, ``le`` of :func:`check_float`) of each field of a
constraint family's tuning; delta must also be below zeta. The nodes' ``erg.<family>.*``
parameter ranges come from here."""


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


ERG_DT_MIN, ERG_DT_MAX = 2e-4, 0.01
"""Governor periods [s] accepted: 100 Hz to 5 kHz (the nodes' ``rate`` range)."""

ERG_BOUNDS: dict[str, dict[str, float]] = {
    'kappa_s': {'gt': 0.0}, 'epsilon': {'gt': 0.0, 'lt': 1.0},
    'delta_alpha': {'ge': 0.0, 'lt': math.pi / 2}, 'kappa_s_yaw': {'gt': 0.0},
    'eta': {'gt': 0.0}, 'eta_psi': {'gt': 0.0}, 's_a': {'gt': 0.0},
    'dt': {'ge': ERG_DT_MIN, 'le': ERG_DT_MAX}, 'reference_speed_max': {'gt': 0.0}}
"""The bounds of each numeric field of the ``erg`` mapping (:func:`parse_erg`), as
:func:`check_float` takes them; the nodes' ``erg.*`` parameter ranges come from here."""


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


@dataclass(frozen=True)
class ErgDesign:
    """Everything Algorithm 1 pre-computes offline (lines 1-4)."""

    p: np.ndarray
    """P of (17), shape (6, 6), on [p - p^v; p_dot]."""
    p_t: np.ndarray
    """Optimally aligned P_T block of (49), shape (2, 2), scaled so Gamma_T = 0.266."""
    gamma_trad: tuple[float, float]
    """(Gamma_{T_max}, Gamma_{T_min}) of (46)."""
    gamma_opt_lyap: tuple[float, float]
    """(Gamma_{T_max}, Gamma_{T_min}) of (52) with P_T."""
    gamma_opt_inv: tuple[float, float]
    """(Gamma_{T_max}, Gamma_{T_min}) of (54) with P_T."""
    gamma_agent: float
    """Gamma_a of (63)."""
    position_gain: float
    """1/2 (k_P + eps (1 - eps) k_D^2), the factor of (57), (60), (63)."""
    thrust_limits: tuple[float, float]
    """(T_min, T_max) [N] used by the design."""

    def to_json(self) -> dict:
        """The keys printed by ``derg_design --json``."""
        return {
            'P': self.p.tolist(),
            'P_T': self.p_t.tolist(),
            'gamma_trad': min(self.gamma_trad),
            'gamma_trad_limits': {'T_max': self.gamma_trad[0], 'T_min': self.gamma_trad[1]},
            'gamma_opt_lyap': min(self.gamma_opt_lyap),
            'gamma_opt_lyap_limits': {'T_max': self.gamma_opt_lyap[0],
                                      'T_min': self.gamma_opt_lyap[1]},
            'gamma_opt_inv': min(self.gamma_opt_inv),
            'gamma_opt_inv_limits': {'T_max': self.gamma_opt_inv[0],
                                     'T_min': self.gamma_opt_inv[1]},
            'gamma_agent': self.gamma_agent,
            'position_gain': self.position_gain,
            'thrust_limits': {'T_min': self.thrust_limits[0], 'T_max': self.thrust_limits[1]},
        }
