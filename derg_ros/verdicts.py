"""The verdicts of a run, written once: instability, collision and deadlock.

The simulator applies the instability rule at every step (:func:`unstable_now`), the
campaign and the figure summaries judge collisions and deadlocks with :func:`collided`
and :func:`deadlocked`, and every table, summary.json and params.json states the rules in
the words of :data:`CRITERIA`, which are built from the constants below.
"""

from __future__ import annotations

import numpy as np

from derg_ros.compiled import elementwise
from derg_ros.model import ATT, VEL
from derg_ros.rotation import tilt_angle
from derg_ros.world import norm

UNSTABLE_TILT = np.deg2rad(60.0)
"""Tilt of the Crazyflie firmware's tumble check (its supervisor's accepted tilt, 0.5 g on
the accelerometer's z axis, 60 deg when stationary) ..."""
TUMBLE_TIME = 1.0
"""... held for longer than this [s] (its accepted tilt time, 1000 ms): the firmware then
cuts the motors, so an agent tilted past :data:`UNSTABLE_TILT` for longer than this is
counted unstable. A shorter excursion (a hard turn that the attitude loop recovers from) is
not."""
UNSTABLE_SPEED = 10.0
"""An agent faster than 10 m/s [m/s] is counted unstable: four times the paper's fastest
governed flight (2.4 m/s), reached only by a vehicle that has lost control (for example a
runaway climb with all four motors saturated, which leaves no torque authority)."""
CRASH_TILT = np.deg2rad(85.0)
"""Past 85 deg the agent is frozen: it has flipped, and ZYX Euler angles near 90 deg pitch
are singular."""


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


COLLISION_TOLERANCE = 1e-9
"""Slack [m] on each collision threshold (floating-point only)."""
DEADLOCK_ERROR = 0.1
"""A stable agent farther than this [m] from its (admissible) goal at the end of a run is
deadlocked."""
AT_REST_SPEED = 1e-3
"""A deadlock whose stuck agents are all slower than this at the end [m/s] is a static one
(an equilibrium of the NF), not an agent still on its way."""
INSTABILITY_RULE = 'tumble check: tilt past 60 deg for more than 1 s'
"""The instability rule's name, stamped into a campaign's ``params.json``: runs judged by
another rule are not mixed in (a resume compares it)."""
CRITERIA = {
    'instability': f'any agent tilted past {np.rad2deg(UNSTABLE_TILT):.0f} deg for more than '
                   f"{TUMBLE_TIME:g} s (the Crazyflie firmware's tumble check), flipped past "
                   f'{np.rad2deg(CRASH_TILT):.0f} deg, faster than {UNSTABLE_SPEED:g} m/s or '
                   'with a non-finite state',
    'collision': 'agents closer than 2 R_a (in the plane for cylinders), or an agent within '
                 'R_o + R_a of an obstacle centre, at any step',
    'deadlock': f'a stable agent farther than {DEADLOCK_ERROR:g} m from its goal at the end',
    'deadlock at rest': f'a deadlock whose stuck agents are all slower than {AT_REST_SPEED:g} '
                        'm/s at the end (D_at_rest of D_speed_known)'}
"""The rules in words, as tables and summaries print them."""


def collided(min_pair_distance: np.ndarray, min_obstacle_clearance: np.ndarray,
             radius: float) -> np.ndarray:
    """The collision verdict (:data:`CRITERIA`): two agents closer than 2 R_a, or an agent
    inside an obstacle's R_o + R_a (clearance (9) below 0), from the smallest of each [m]
    over a run (or a step); any shapes that broadcast."""
    return ((np.asarray(min_pair_distance) < 2.0 * radius - COLLISION_TOLERANCE)
            | (np.asarray(min_obstacle_clearance) < -COLLISION_TOLERANCE))


def deadlocked(final_error: np.ndarray, unstable: np.ndarray) -> np.ndarray:
    """The deadlock verdict per agent (:data:`CRITERIA`): stable, and farther than
    :data:`DEADLOCK_ERROR` from its goal at the end [m]."""
    return (np.asarray(final_error) > DEADLOCK_ERROR) & ~np.asarray(unstable, dtype=bool)
