"""The verdicts of a run, written once: instability, collision and deadlock.

The instability rule's thresholds are here and its compiled form in
:mod:`derg_ros.core.instability` (the simulator applies it at every step); the campaign and the
figure summaries judge collisions and deadlocks with :func:`collided` and
:func:`deadlocked`, and every table, summary.json and params.json states the rules in the
words of :data:`CRITERIA`, which are built from the constants below. Nothing here is
compiled: a node that needs only a threshold (the agent's speed bound) imports no ufunc.
"""

from __future__ import annotations

import numpy as np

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


COLLISION_TOLERANCE = 1e-9
"""Slack [m] on each collision threshold (floating-point only)."""
DEADLOCK_ERROR = 0.1
"""A stable agent farther than this [m] from its (admissible) goal at the end of a run is
deadlocked."""
AT_REST_SPEED = 0.01
"""An agent slower than this [m/s] ... """
REST_WINDOW = 1.0
"""... throughout the last this [s] of a run is at rest. A deadlock (D, the paper's "static
final error at the end of the simulation", section 8.5) is a stable agent at rest farther
than :data:`DEADLOCK_ERROR` from its goal; one still on its way there is D_moving."""
INSTABILITY_RULE = 'tumble check: tilt past 60 deg for more than 1 s'
"""The instability rule's name, stamped into a campaign's ``params.json``: runs judged by
another rule are not mixed in (a resume compares it)."""
CRITERIA = {
    'instability': f'any agent tilted past {np.rad2deg(UNSTABLE_TILT):.0f} deg for more than '
                   f"{TUMBLE_TIME:g} s (the Crazyflie firmware's tumble check), flipped past "
                   f'{np.rad2deg(CRASH_TILT):.0f} deg, faster than {UNSTABLE_SPEED:g} m/s or '
                   'with a non-finite state',
    'collision': 'agents closer than 2 R_a (in the plane for cylinders), an agent within '
                 'R_o + R_a of an obstacle centre, or an agent past a wall (clearance (8) '
                 'below 0), at any step; C_wall counts the runs with a wall violation',
    'deadlock': f'a stable agent at rest (slower than {AT_REST_SPEED:g} m/s throughout the '
                f'last {REST_WINDOW:g} s) farther than {DEADLOCK_ERROR:g} m from its goal at '
                "the end (the paper's static final error)",
    'deadlock moving': f'no deadlock, but a stable agent farther than {DEADLOCK_ERROR:g} m '
                       'from its goal at the end and still moving (D_moving)'}
"""The rules in words, as tables and summaries print them."""


def wall_violated(min_wall_clearance: np.ndarray) -> np.ndarray:
    """An agent past a wall: its clearance (8), the smallest over a run (or a step) [m],
    below 0 (the wall part of :func:`collided`)."""
    return np.asarray(min_wall_clearance) < -COLLISION_TOLERANCE


def pair_collided(pair: np.ndarray, radius: float) -> np.ndarray:
    """Two agents closer than 2 R_a: the smallest pair distance [m] over a run (or a
    step) (the agent part of :func:`collided`)."""
    return np.asarray(pair) < 2.0 * radius - COLLISION_TOLERANCE


def obstacle_collided(obstacle: np.ndarray) -> np.ndarray:
    """An agent inside an obstacle's R_o + R_a: its clearance (9), the smallest over a
    run (or a step) [m], below 0 (the obstacle part of :func:`collided`)."""
    return np.asarray(obstacle) < -COLLISION_TOLERANCE


def collided(*, pair: np.ndarray, obstacle: np.ndarray, wall: np.ndarray,
             radius: float) -> np.ndarray:
    """The collision verdict (:data:`CRITERIA`) from the smallest pair distance, obstacle
    clearance (9) and wall clearance (8) [m] over a run (or a step), any shapes that
    broadcast: two agents closer than 2 R_a, an agent inside an obstacle's R_o + R_a, or
    an agent past a wall. +inf (no obstacle, no wall) never collides; NaN neither (the
    instability verdict counts a non-finite state)."""
    return pair_collided(pair, radius) | obstacle_collided(obstacle) | wall_violated(wall)


def stuck(final_error: np.ndarray, unstable: np.ndarray) -> np.ndarray:
    """Per agent: stable, and farther than :data:`DEADLOCK_ERROR` from its goal at the end
    [m] (a deadlock if at rest, D_moving if not)."""
    return (np.asarray(final_error) > DEADLOCK_ERROR) & ~np.asarray(unstable, dtype=bool)


def at_rest(late_speed: np.ndarray) -> np.ndarray:
    """Per agent: slower than :data:`AT_REST_SPEED` throughout the last :data:`REST_WINDOW`
    of the run, from its largest speed there [m/s]."""
    return np.asarray(late_speed) < AT_REST_SPEED


def deadlocked(final_error: np.ndarray, unstable: np.ndarray, late_speed: np.ndarray
               ) -> np.ndarray:
    """The deadlock verdict per agent (:data:`CRITERIA`): :func:`stuck` and
    :func:`at_rest`."""
    return stuck(final_error, unstable) & at_rest(late_speed)
