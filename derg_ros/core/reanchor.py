"""A state that does not match its applied reference: the certified level, and Algorithm 1's
initialisation done again.

ERG's argument holds only while the state lies in the certified set of the applied reference
v: the sublevel set V(x, v) <= Gamma of the saturation DSM, (47), (53) or (55). The governor
keeps it there by moving v slowly; it cannot when the state jumps under a still v: a
simulator or a vehicle restarted at its start point, a vehicle reset, a motion-capture
glitch that is then confirmed, a new odometry source. Holding v (Delta = 0) is then not
safe: the PSC drives the vehicle at v from far outside the set, and the motors saturate.

Two rules, one level:

- :func:`certified_level` is V / Gamma_min of the strategy's Lyapunov block, P (16) for
  trad_lyap, P_T (48) otherwise, with the thresholds of the offline design; 1 on the
  boundary of the certified set at rest.
- The state is *outside the set of v* when the level exceeds :data:`MISMATCH_LEVEL`: the
  governor itself keeps it below 1.004 in every shipped scenario (Figs. 8-13 offline,
  docs/plausibility.md), so the rule never fires in governed flight.
- ``sim_world`` (the stand-in for the drone's firmware) takes a p^v only when the vehicle's
  state is inside the set of that p^v (:class:`~derg_ros.core.plausibility.ReferenceGuard`'s
  ``inside`` test), and otherwise holds the vehicle where it is.
- ``derg_agent`` re-anchors v at the measured state, v = (p, psi) as Algorithm 1 line 5
  initialises it, once :data:`REANCHOR_CONFIRMATIONS` consecutive odometry samples,
  each consistent with the one before (:func:`samples_consistent`), all lie outside the set
  (:class:`Reanchor`). Until then it holds v.
- The batched simulator does the same, on request, for every agent of every world at once
  (:class:`BatchReanchor`): a vehicle teleported offline (``simulate_batch``'s
  ``teleports``) re-anchors as derg_agent would. It measures the true state, so every
  sample is consistent; it only counts the consecutive steps outside the set.
"""

from __future__ import annotations

import math

import numpy as np

from derg_ros.core.compiled import kernel, writable
from derg_ros.core.governor_constants import DSM_TRAD_LYAP, Governor
from derg_ros.core.model import ATT, POS, VEL
from derg_ros.core.safety_margin import block_quadratic, block_quadratic_rows
from derg_ros.core.verdicts import UNSTABLE_SPEED

MISMATCH_LEVEL = 2.0
"""V / Gamma_min above which a state is outside the certified set of its applied
reference (twice the level the governor keeps; at rest about 0.8 m of position error for
the Crazyflie with opt_inv, against 0.56 m on the set's boundary)."""
REANCHOR_CONFIRMATIONS = 10
"""Consecutive odometry samples outside the set (20 ms at 500 Hz) before an agent
re-anchors v at the measured state: one spoofed or glitched sample never moves v."""
SAMPLE_SLACK = 0.05
"""[m] Allowed beyond the motion the reported velocity explains between two consecutive
samples (sample jitter, integration error)."""


def level_block(gov: Governor) -> tuple[np.ndarray, float]:
    """(block (2, 2) C-contiguous, Gamma_min) of ``gov``'s saturation strategy: P (16) for
    trad_lyap, P_T (48) otherwise, and the threshold the level is measured in."""
    c = gov.constants
    block = c[0]['p_block'] if c[0]['dsm'] == DSM_TRAD_LYAP else c[0]['p_t']
    return np.ascontiguousarray(block), float(c[0]['gamma_min'])


@kernel
def sample_level(block: np.ndarray, gamma: float, x: np.ndarray, v: np.ndarray) -> float:
    """V(x, v) / Gamma of one sample: x (12,) a state, v (>= 3,) its applied reference [m;
    world], ``block`` (2, 2) the form of V and ``gamma`` its threshold (:func:`level_block`)."""
    return block_quadratic(block, x[0:3] - v[0:3], x[6:9]) / gamma


def certified_level(x: np.ndarray, v: np.ndarray, gov: Governor) -> np.ndarray:
    """V(x, v) / Gamma_min of ``gov``'s saturation strategy, (...): x (..., 12) states,
    v (..., >= 3) applied references [m; world]. The level set 1 is the boundary of the
    certified set (eqs. (16), (47) with P; (48), (53), (55) with P_T)."""
    block, gamma = level_block(gov)
    x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
    if x.ndim == 1:          # one agent's sample: the compiled form itself
        return np.float64(sample_level(block, gamma, writable(np.ascontiguousarray(x)),
                                       writable(np.ascontiguousarray(v))))
    return block_quadratic_rows(block, x[..., POS] - v[..., :3], x[..., VEL]) / gamma


def outside_certified_set(x: np.ndarray, v: np.ndarray, gov: Governor) -> np.ndarray:
    """Where the state is outside the certified set of v: level > :data:`MISMATCH_LEVEL`
    (a non-finite level counts as outside)."""
    with np.errstate(invalid='ignore'):
        return ~(certified_level(x, v, gov) <= MISMATCH_LEVEL)


def samples_consistent(previous: np.ndarray, previous_stamp: float, x: np.ndarray,
                       stamp: float) -> bool:
    """Whether two consecutive odometry samples (12,) can be one vehicle's motion: the
    position moved no farther than the larger of their reported speeds (at most the
    speed at which a vehicle counts as unstable) explains over the stamps' difference,
    plus :data:`SAMPLE_SLACK`."""
    a, b = previous.tolist(), x.tolist()          # floats: no array per sample
    speed = min(max(math.hypot(*a[6:9]), math.hypot(*b[6:9])), UNSTABLE_SPEED)
    step = math.dist(a[:3], b[:3])
    return step <= speed * max(stamp - previous_stamp, 0.0) + SAMPLE_SLACK


class Reanchor:
    """One agent's count of consecutive odometry samples outside the certified set of its
    v, and the re-anchored v once they are confirmed."""

    def __init__(self, confirmations: int = REANCHOR_CONFIRMATIONS) -> None:
        self.confirmations = confirmations
        self.count = 0
        """Consecutive consistent samples outside the set so far."""
        self.previous: np.ndarray | None = None
        self.previous_stamp = -np.inf
        self.done = 0
        """Re-anchors so far."""
        self._block: tuple[Governor, np.ndarray, float] | None = None

    def observe(self, x: np.ndarray, stamp: float, v: np.ndarray, gov: Governor
                ) -> np.ndarray | None:
        """Take one accepted odometry sample x (12,) stamped ``stamp`` [s] against the
        applied reference v (4,); returns the re-anchored v = (p, psi) once
        :attr:`confirmations` consecutive, mutually consistent samples were outside the
        set, else None. An inconsistent sample starts the count again from itself."""
        outside = not self.level(x, v, gov) <= MISMATCH_LEVEL       # NaN is outside
        previous, previous_stamp = self.previous, self.previous_stamp
        self.previous, self.previous_stamp = x.copy(), stamp
        if not outside:                # every governed sample: no consistency test needed
            self.count = 0
            return None
        consistent = (previous is not None
                      and samples_consistent(previous, previous_stamp, x, stamp))
        self.count = self.count + 1 if consistent else 1
        if self.count < self.confirmations:
            return None
        self.count = 0
        self.done += 1
        return np.array([*x[POS], x[ATT][2]])

    def level(self, x: np.ndarray, v: np.ndarray, gov: Governor) -> float:
        """:func:`certified_level` of one sample x (12,) against v (4,), with ``gov``'s
        block and threshold taken once (the 500 Hz path: one compiled call a sample)."""
        if self._block is None or self._block[0] is not gov:
            self._block = (gov, *level_block(gov))
        _, block, gamma = self._block
        return sample_level(block, gamma, x, v)

    @property
    def pending(self) -> bool:
        """Whether samples outside the set are being confirmed (v is held meanwhile)."""
        return self.count > 0


class BatchReanchor:
    """:class:`Reanchor` for M worlds x N agents of the batched simulator, which measures
    the true state (no spoofed samples to tell apart): v re-anchored at (p, psi) once
    :data:`REANCHOR_CONFIRMATIONS` consecutive steps found the state outside the certified
    set of v."""

    def __init__(self, shape: tuple[int, ...],
                 confirmations: int = REANCHOR_CONFIRMATIONS) -> None:
        self.confirmations = confirmations
        self.count = np.zeros(shape, dtype=np.int64)
        """Consecutive steps outside the set so far, (M, N)."""
        self.done = np.zeros(shape, dtype=np.int64)
        """Re-anchors so far, (M, N)."""

    def apply(self, x: np.ndarray, v: np.ndarray, gov: Governor) -> np.ndarray:
        """Count this step's states x (M, N, 12) against v (M, N, 4) and re-anchor v in
        place where the count is reached; returns where it was, (M, N)."""
        outside = outside_certified_set(x, v, gov)
        self.count = np.where(outside, self.count + 1, 0)
        due = self.count >= self.confirmations
        if due.any():
            v[due, :3] = x[due][:, POS]
            v[due, 3] = x[due][:, ATT][:, 2]
            self.count[due] = 0
            self.done += due
        return due

    def keep_worlds(self, keep: np.ndarray) -> None:
        """Only the worlds ``keep`` (M,) bool run on."""
        self.count, self.done = self.count[keep], self.done[keep]
