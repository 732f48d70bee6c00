"""The instability rule of :mod:`derg_ros.core.verdicts`, compiled: the Crazyflie firmware's
tumble check, a flip, a runaway speed or a non-finite state. Its ufuncs serve the numpy
callers (a recorded trajectory, :func:`unstable_along`) and the compiled simulator's loop
(:mod:`derg_ros.sim.closed_loop`), which calls them on scalars.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import elementwise
from derg_ros.core.model import ATT, VEL
from derg_ros.core.rotation import tilt_angle
from derg_ros.core.verdicts import CRASH_TILT, TUMBLE_TIME, UNSTABLE_SPEED, UNSTABLE_TILT
from derg_ros.core.world import norm


@elementwise('float64(float64, float64, float64)')
def tilted_time_after(previous: float, tilt: float, dt: float) -> float:
    """Time [s] tilted past :data:`UNSTABLE_TILT` without a break, after one more sample
    ``dt`` later with tilt ``tilt`` [rad] (0 once the agent is back below it, or for a NaN
    tilt). Scalars or arrays (a ufunc; compiled code calls it on scalars)."""
    return previous + dt if tilt > UNSTABLE_TILT else 0.0


@elementwise('boolean(float64, float64, boolean, boolean)')
def unstable_now(tilted_time: float, speed: float, finite: bool, crashed: bool) -> bool:
    """The instability criterion: tilted past :data:`UNSTABLE_TILT` for longer than
    :data:`TUMBLE_TIME` (the firmware's tumble check), faster than :data:`UNSTABLE_SPEED`,
    flipped past :data:`CRASH_TILT`, or a non-finite state. Scalars or arrays (a ufunc)."""
    return tilted_time > TUMBLE_TIME or speed > UNSTABLE_SPEED or not finite or crashed


def unstable_along(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """:func:`unstable_now` of a recorded trajectory: times (T,) [s], states (T, ..., 12) ->
    (T, ...) whether each agent has been unstable by each sample (the running rule of
    :func:`simulate_batch`, with each sample's time since the one before)."""
    tilt, speed = tilt_angle(x[..., ATT]), norm(x[..., VEL])
    finite = np.isfinite(x).all(axis=-1)
    gaps = np.diff(t, prepend=t[0] - (t[1] - t[0] if len(t) > 1 else 0.0))
    out = np.zeros(tilt.shape, dtype=bool)
    held = np.zeros(tilt.shape[1:])
    ever = np.zeros(tilt.shape[1:], dtype=bool)
    for k in range(len(t)):
        held = tilted_time_after(held, tilt[k], gaps[k])
        ever |= unstable_now(held, speed[k], finite[k], tilt[k] > CRASH_TILT)
        out[k] = ever
    return out
