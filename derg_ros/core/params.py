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
from dataclasses import dataclass, field

import numpy as np

from derg_ros.core.checks import (
    ConfigError,
)

DSM_STRATEGIES = ('trad_lyap', 'opt_lyap', 'opt_inv')
CERTIFICATES = ('sampled', 'proven')
"""What the saturation DSMs rest on (``erg.certificate``): the paper's thresholds with the
attitude set checked on sampled trajectories, or the proven invariant set of the whole
12-state loop (docs/certificate_holes.md)."""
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
    certificate: str = 'sampled'
    """:data:`CERTIFICATES`: ``sampled`` (the strategy's DSM with :attr:`attitude_set`) or
    ``proven`` (every strategy's DSM from the proven invariant set of
    :attr:`ErgDesign.proven`, which then replaces the attitude set)."""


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


ERG_DT_MIN, ERG_DT_MAX = 2e-4, 0.01
"""Governor periods [s] accepted: 100 Hz to 5 kHz (the nodes' ``rate`` range)."""

ERG_BOUNDS: dict[str, dict[str, float]] = {
    'kappa_s': {'gt': 0.0}, 'epsilon': {'gt': 0.0, 'lt': 1.0},
    'delta_alpha': {'ge': 0.0, 'lt': math.pi / 2}, 'kappa_s_yaw': {'gt': 0.0},
    'eta': {'gt': 0.0}, 'eta_psi': {'gt': 0.0}, 's_a': {'gt': 0.0},
    'dt': {'ge': ERG_DT_MIN, 'le': ERG_DT_MAX}, 'reference_speed_max': {'gt': 0.0}}
"""The bounds of each numeric field of the ``erg`` mapping (:func:`parse_erg`), as
:func:`check_float` takes them; the nodes' ``erg.*`` parameter ranges come from here."""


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
    proven: np.ndarray | None = None
    """P (12, 12) of the proven invariant set {e^T P e <= 1} of the 12-state loop, e the
    state error about hover in the frame of psi^v (:mod:`derg_ros.design.proven_set`);
    None where it was not computed."""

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
