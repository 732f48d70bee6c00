"""Faults the paper's certificate does not cover, injected into the batched simulator.

The certificate assumes a perfect model, fresh data and references chosen by the governor.
``derg_faults`` (:mod:`derg_ros.campaign.fault_runs`) measures how much of each departure the
D-ERG survives. Every fault enters the plant, the odometry or the radio, never the
governor's own model (its design, its Gamma and its PSC constants stay the datasheet's):

- ``mass``, ``thrust_constant``: each agent's true m, or K_T (thrust and roll/pitch rows of
  the mixer (6)), is off by the level, with a random sign per agent;
- ``odometry_noise``: white noise on the odometry's position [m] and velocity [m/s];
  ``odometry_bias``: a constant offset [m] of the position, random direction per agent;
- ``frozen_odometry``: from :data:`ONSET` on, agent 0's odometry repeats its position and
  velocity of that instant (fresh stamps, so no staleness rule catches it);
- ``stopped_governor``: from :data:`ONSET` on, agent 0's governor no longer runs; its
  drone holds the last p^v, which its neighbours still receive;
- ``wind``: "1 - cosine" gusts (the discrete gust shape of MIL-F-8785C) of external force,
  peak the level times the agent's weight, one after another per agent (:data:`GUST_LENGTH`,
  :data:`GUST_CALM`), each from a random direction;
- ``radio_loss``, ``radio_delay``, ``radio_jitter``: the radio model's own parameters
  (:class:`~derg_ros.radio.link.RadioParams`);
- ``goals``: adversarial desired references at :data:`GOAL_RATE` (:func:`goal_stream`):
  random points of the cube, obstacle centres and points beyond the walls, or random
  points of which :data:`NON_FINITE_SHARE` are not finite, until :data:`ADVERSARY_UNTIL`;
  then each agent's own goal again.

Odometry is position and velocity (what motion capture gives). Attitude and body rates
come from the vehicle's IMU and are never faulty. The governor and the PSC both read the
odometry, as on a Crazyflie whose controller runs on the estimate the motion capture feeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.core.identified_plant import PLANT_MASS, PLANT_RPM2THRUST
from derg_ros.core.model import POS, VEHICLE_MASS, VEL
from derg_ros.core.params import VehicleParams
from derg_ros.core.plausibility import goal_accepted

FAULT_LEVELS: dict[str, tuple] = {
    'none': (0.0,),
    'mass': (0.05, 0.10, 0.20, 0.30, 0.40),
    'thrust_constant': (0.05, 0.10, 0.20, 0.30, 0.40),
    'odometry_noise': (0.01, 0.025, 0.05, 0.10, 0.20),
    'odometry_bias': (0.01, 0.025, 0.05, 0.10, 0.20, 0.40),
    'frozen_odometry': (1.0,),
    'stopped_governor': (1.0,),
    'wind': (0.05, 0.10, 0.20, 0.35, 0.50),
    'radio_loss': (0.1, 0.3, 0.5, 0.7, 0.9),
    'radio_delay': (0.01, 0.03, 0.05, 0.10, 0.20),
    'radio_jitter': (0.005, 0.01, 0.05),
    'goals': ('random', 'inadmissible', 'non_finite'),
}
"""Every fault class and its levels, mildest first (the robustness margin is the first
level with a collision). The issue's ranges (m and K_T up to 20%, odometry noise up to 5 cm
and bias up to 5 cm, loss up to 50%, delay up to 50 ms, jitter up to 10 ms, wind up to 20%
of the weight) are extended until the guarantee ends, where it does: :data:`ISSUE_RANGE`."""

ISSUE_RANGE = {'mass': 0.20, 'thrust_constant': 0.20, 'odometry_noise': 0.05,
               'odometry_bias': 0.05, 'wind': 0.20, 'radio_loss': 0.5, 'radio_delay': 0.05,
               'radio_jitter': 0.01}
"""The largest level of each class the issue asks for; the levels above it are ours."""

FAULT_UNITS = {
    'none': '', 'mass': 'relative error of m', 'thrust_constant': 'relative error of K_T',
    'odometry_noise': 'sigma of position [m]; velocity sigma = 2/s times it (0.1 m/s at 5 cm)',
    'odometry_bias': 'position offset [m]', 'frozen_odometry': 'agent 0 from the onset',
    'stopped_governor': 'agent 0 from the onset', 'wind': 'peak gust force / weight',
    'radio_loss': 'packet loss probability', 'radio_delay': 'latency [s]',
    'radio_jitter': 'extra latency, uniform in [0, level] [s]',
    'goals': 'adversarial goal stream'}
"""What a level of each class is, for the tables."""

NOISE_VELOCITY_PER_POSITION = 2.0
"""Velocity noise sigma [m/s] per metre of position noise sigma: the issue's worst case,
5 cm and 0.1 m/s, at the top level."""
ONSET = 3.0
"""[s] When agent 0's governor stops or its odometry freezes: mid-flight (the longest
transition of a Table 2 world takes about 7 s)."""
GUST_LENGTH = (0.5, 2.0)
"""[s] A gust's duration, uniform in this range ..."""
GUST_CALM = (0.0, 1.0)
"""... and the calm after it [s], uniform in this range."""
GOAL_RATE = 10.0
"""[Hz] Messages of an adversarial goal stream."""
ADVERSARY_UNTIL = 10.0
"""[s] The adversarial stream stops here; each agent's own goal is sent again, so that D
and the time to goal measure the recovery."""
NON_FINITE_SHARE = 0.3
"""Share of the messages of the ``non_finite`` stream with a NaN or an infinity."""
BEYOND_WALL = (0.5, 3.0)
"""[m] How far beyond a wall an ``inadmissible`` goal lies, uniform in this range."""


@dataclass(frozen=True)
class Fault:
    """One fault class at one level (:data:`FAULT_LEVELS`)."""

    kind: str
    level: float | str

    def __post_init__(self) -> None:
        if self.kind not in FAULT_LEVELS:
            raise ValueError(f'fault {self.kind!r}: expected one of {", ".join(FAULT_LEVELS)}')
        if self.level not in FAULT_LEVELS[self.kind]:
            raise ValueError(f'fault {self.kind!r}: level {self.level!r} is not one of '
                             f'{FAULT_LEVELS[self.kind]}')

    @property
    def acts_at_rest(self) -> bool:
        """Whether the fault goes on acting on a swarm at rest at its goals (wind, odometry
        noise): its worlds must not retire early."""
        return self.kind in ('wind', 'odometry_noise')

    @property
    def in_issue_range(self) -> bool:
        """Whether the level is within the issue's range of its class (:data:`ISSUE_RANGE`;
        the classes without a range are all in it)."""
        top = ISSUE_RANGE.get(self.kind)
        return top is None or self.level <= top

    @property
    def label(self) -> str:
        """``kind`` or ``kind_level`` (file names, table rows)."""
        if len(FAULT_LEVELS[self.kind]) == 1:
            return self.kind
        return f'{self.kind}_{self.level:g}' if isinstance(self.level, float) else \
            f'{self.kind}_{self.level}'


def all_faults() -> list[Fault]:
    """Every class at every level, in the order of :data:`FAULT_LEVELS`."""
    return [Fault(kind, level) for kind, levels in FAULT_LEVELS.items() for level in levels]


def unit_vectors(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Directions uniform on the sphere, (*shape, 3)."""
    d = rng.normal(size=shape + (3,))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


class FaultInjection:
    """One fault in a batch of M worlds x N agents, for
    :func:`~derg_ros.sim.simulator.simulate_batch` (``faults=``).

    Its draws that stay fixed over a run (signs, bias directions, gusts) come from one
    generator per world (``world_seeds``), so a world's fault does not depend on the batch
    it runs in; the white noise comes from one generator per batch."""

    def __init__(self, fault: Fault, vehicle: VehicleParams, world_seeds: list[int],
                 n: int, *, horizon: float) -> None:
        self.fault, self.vehicle = fault, vehicle
        m = len(world_seeds)
        kind, level = fault.kind, fault.level
        rngs = [np.random.default_rng([0xFA17, s]) for s in world_seeds]
        self.noise = np.random.default_rng([0xFA17, *world_seeds])
        self.sign = np.stack([rng.choice([-1.0, 1.0], size=n) for rng in rngs])
        self.bias = (np.stack([unit_vectors(rng, (n,)) for rng in rngs]) * level
                     if kind == 'odometry_bias' else None)
        self.frozen: np.ndarray | None = None
        self.gusts = _gust_schedule(rngs, n, horizon) if kind == 'wind' else None
        self.gust_index = np.zeros((m, n), dtype=np.int64)
        self.sensed = None if kind not in ('odometry_noise', 'odometry_bias',
                                           'frozen_odometry') else np.empty((m, n, 12))

    def start(self, loop, x: np.ndarray) -> None:
        """Set each agent's true plant in the closed loop (:class:`ClosedLoop`): its m, K_T
        and the true R_a the clearances are judged with. On an identified plant the same
        errors scale its mass and its thrust polynomial (thrust and the roll and pitch
        torques, as K_T does in (6))."""
        kind, level = self.fault.kind, self.fault.level
        loop.radius = float(self.vehicle.radius)
        scale = 1.0 + level * self.sign
        if kind == 'mass':
            loop.vehicles[..., VEHICLE_MASS] *= scale
            loop.plant_constants[..., PLANT_MASS] *= scale
        elif kind == 'thrust_constant':
            loop.mixers[..., :3, :] *= scale[..., None, None]
            loop.plant_constants[..., PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3] *= scale[
                ..., None]

    def keep_worlds(self, keep: np.ndarray) -> None:
        """Drop the worlds not in the (M,) mask ``keep`` (the simulator retired them)."""
        self.sign = self.sign[keep]
        self.gust_index = self.gust_index[keep]
        if self.bias is not None:
            self.bias = self.bias[keep]
        if self.frozen is not None:
            self.frozen = self.frozen[keep]
        if self.gusts is not None:
            self.gusts = tuple(a[keep] for a in self.gusts)
        if self.sensed is not None:
            self.sensed = self.sensed[keep]

    def apply(self, t: float, x: np.ndarray, loop) -> np.ndarray | None:
        """This step's faults at time t [s]: the loop's forces and governing mask, and the
        odometry (M, N, 12) the governor and the PSC read (None: the true state)."""
        kind, level = self.fault.kind, self.fault.level
        if kind == 'stopped_governor' and t >= ONSET:
            loop.governing[:, 0] = False
        elif kind == 'wind':
            loop.forces[...] = self.gust_force(t, loop.vehicles[..., VEHICLE_MASS])
        if self.sensed is None:
            return None
        sensed = self.sensed
        sensed[...] = x
        if kind == 'odometry_noise':
            sensed[..., POS] += self.noise.normal(scale=level, size=x.shape[:2] + (3,))
            sensed[..., VEL] += self.noise.normal(scale=NOISE_VELOCITY_PER_POSITION * level,
                                                  size=x.shape[:2] + (3,))
        elif kind == 'odometry_bias':
            sensed[..., POS] += self.bias
        elif t >= ONSET:                                          # frozen odometry
            if self.frozen is None:
                self.frozen = np.concatenate([x[:, 0, POS], x[:, 0, VEL]], axis=-1)
            sensed[:, 0, POS], sensed[:, 0, VEL] = self.frozen[:, :3], self.frozen[:, 3:]
        return sensed

    def gust_force(self, t: float, mass: np.ndarray) -> np.ndarray:
        """The wind's external force (M, N, 3) [N, world] at t: within a gust of length L
        from t_0, F = F_peak (1 - cos(2 pi (t - t_0) / L)) / 2 along its direction, with
        F_peak = level m g; zero in the calm between gusts."""
        starts, lengths, directions = self.gusts
        idx = self.gust_index
        end = np.take_along_axis(starts + lengths, idx[..., None], axis=-1)[..., 0]
        idx += (t >= end) & (idx < starts.shape[-1] - 1)
        t0 = np.take_along_axis(starts, idx[..., None], axis=-1)[..., 0]
        length = np.take_along_axis(lengths, idx[..., None], axis=-1)[..., 0]
        phase = (t - t0) / length
        shape = np.where((phase >= 0.0) & (phase <= 1.0),
                         0.5 * (1.0 - np.cos(2.0 * np.pi * phase)), 0.0)
        direction = np.take_along_axis(directions, idx[..., None, None], axis=-2)[..., 0, :]
        peak = self.fault.level * mass * self.vehicle.gravity
        return (peak * shape)[..., None] * direction


def _gust_schedule(rngs: list[np.random.Generator], n: int, horizon: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per world and agent, gusts one after another over the horizon: start times [s],
    lengths [s] (M, N, K) and directions (M, N, K, 3)."""
    count = int(np.ceil(horizon / GUST_LENGTH[0])) + 1
    starts, lengths, directions = [], [], []
    for rng in rngs:
        length = rng.uniform(*GUST_LENGTH, size=(n, count))
        calm = rng.uniform(*GUST_CALM, size=(n, count))
        start = np.cumsum(length + calm, axis=1) - length - calm + rng.uniform(
            0.0, GUST_CALM[1], size=(n, 1))
        starts.append(start)
        lengths.append(length)
        directions.append(unit_vectors(rng, (n, count)))
    return np.stack(starts), np.stack(lengths), np.stack(directions)


def goal_stream(kind: str, rng: np.random.Generator, goals: np.ndarray,
                obstacles: np.ndarray, half_side: float) -> tuple[np.ndarray, np.ndarray]:
    """An adversarial stream of desired references for M worlds x N agents: its message
    times [s] (S,) and messages (S, M, N, 4), the last one each agent's own ``goals``
    (M, N, 4) at :data:`ADVERSARY_UNTIL`.

    ``random``: points uniform in the cube [-half_side, half_side]^3 (some within the wall
    margins). ``inadmissible``: each message an obstacle centre of the world
    (``obstacles`` (M, K, 3)) or, half of them, a point :data:`BEYOND_WALL` beyond a random
    wall. ``non_finite``: random points, of which :data:`NON_FINITE_SHARE` have a NaN or an
    infinity in a random entry. Pass the messages through :func:`accepted_goals`."""
    times = np.arange(1, int(round(ADVERSARY_UNTIL * GOAL_RATE)) + 1) / GOAL_RATE
    m, n = goals.shape[:2]
    s = len(times) - 1
    msgs = np.zeros((s, m, n, 4))
    msgs[..., :3] = rng.uniform(-half_side, half_side, size=(s, m, n, 3))
    if kind == 'inadmissible':
        k = obstacles.shape[1]
        which = rng.integers(0, k, size=(s, m, n)) if k else None
        beyond = rng.uniform(*BEYOND_WALL, size=(s, m, n))
        axis = rng.integers(0, 3, size=(s, m, n))
        side = rng.choice([-1.0, 1.0], size=(s, m, n))
        wall = msgs[..., :3].copy()
        np.put_along_axis(wall, axis[..., None], (side * (half_side + beyond))[..., None],
                          axis=-1)
        use_wall = rng.random((s, m, n)) < 0.5 if k else np.ones((s, m, n), dtype=bool)
        inside = (np.take_along_axis(obstacles[None], which[..., None].repeat(3, -1), axis=2)
                  if k else wall)
        msgs[..., :3] = np.where(use_wall[..., None], wall, inside)
    elif kind == 'non_finite':
        bad = rng.random((s, m, n)) < NON_FINITE_SHARE
        entry = rng.integers(0, 4, size=(s, m, n))
        value = rng.choice([np.nan, np.inf, -np.inf], size=(s, m, n))
        for c in range(4):
            msgs[..., c] = np.where(bad & (entry == c), value, msgs[..., c])
    elif kind != 'random':
        raise ValueError(f'goal stream {kind!r}: expected random, inadmissible or non_finite')
    return times, np.concatenate([msgs, goals[None]], axis=0)


def accepted_goals(messages: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The desired reference in force after each message (S, M, N, 4): a message that
    :func:`~derg_ros.core.plausibility.goal_accepted` refuses leaves the one before (``first``
    (M, N, 4) before any), as in ``derg_agent``."""
    out = np.empty_like(messages)
    current = np.array(first, dtype=float)
    for k, msg in enumerate(messages):
        ok = goal_accepted(msg)
        current = np.where(ok[..., None], msg, current)
        out[k] = current
    return out
