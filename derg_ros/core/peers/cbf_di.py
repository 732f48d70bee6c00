"""Second-order CBF-QP on the double-integrator model of the closed loop (``cbf_di``).

The pre-stabilized quadrotor is modelled as a double integrator, d^2p/dt^2 = a, where a is
the outer loop's acceleration command of (12), a = K_P (p^v - p) - K_D dp/dt. Its input
bound comes from T_max: in the box |a_x|, |a_y|, |a_z| <= a_b, the largest cube whose
thrust ||T^d|| = m ||a + g e3|| never exceeds T_max
(:func:`~derg_ros.core.governor_constants.acceleration_box`, 5.38 m/s^2 for the Crazyflie).
The filter works on a, then gives the PSC the reference that commands it,
p^v = p + (a + K_D dp/dt) / K_P.

Each constraint with distance d(p) >= D (unit normal n = grad d) gets the braking barrier
of Wang, Ames and Egerstedt 2017 ("Safety barrier certificates for collisions in multirobot
systems", IEEE T-RO 33(3), section IV, their h_ij for double integrators):

    h = sqrt(2 alpha (d - D)) + d_dot,

h >= 0 says that the closing speed -d_dot can still be braked to zero at the rate alpha
before d reaches D (inside, d < D, the root takes the sign of d - D): alpha = a_b for
walls and obstacles, 2 a_b for a pair (both brake).
With d_dot = n^T dv and d_ddot = n^T da + (||dv||^2 - d_dot^2) / d (0 for a wall), the CBF
condition dh/dt >= -gamma h (Ames et al. 2017, eq. (11), alpha(h) = gamma h) is linear in
the acceleration:

    n^T a >= -gamma h - alpha d_dot / sqrt(2 alpha (d - D)) - (||dv||^2 - d_dot^2) / d,

where dv is the agent's velocity (walls, obstacles) or the relative velocity v_i - v_k
(agents, half of the bound for each agent as in Wang et al., so that both halves add up to
the pair's condition). Distances are in the agents' metric (xy for cylinders, whose
velocities are then taken in xy too). D: the static margin delta_w for walls,
R_o + R_a + delta_o for obstacles, 2 R_a + m_k + delta_a for agents (m_k the stale-data
margin; the neighbours' positions and velocities come over the radio).

The QP min ||a - a_nom||^2 over these half-spaces and the box is solved exactly by
:func:`~derg_ros.core.projection.nearest_point_into` (a constraint already implied by the box
is left out). The nominal a_nom = K_D (u_nom(p) - dp/dt) tracks the peers' nominal velocity
u_nom (:func:`~derg_ros.core.peers.cbf.nominal_velocity_into`, the attraction (27) at the
nominal speed s) with the smoothing radius eta = s K_D / K_P: within it a_nom is the PSC's
own law towards the goal, K_P (r - p) - K_D dp/dt. Where the box and the barriers admit no
acceleration (a closing speed that can no longer be braked within the box, or barriers in
conflict), the input bound stays hard: the agent brakes as hard as the box allows against
the barrier that is most out of reach (a = a_b sgn(n_j), the box's best point for row j)
and the step reports ``PROJECTION_HELD``. (Dropping the box instead asked the PSC for
motor voltages of 10^4 V in the wall test, and still hit the wall.)

A reaction time tau (``FilterParams.cbf_lag``, ``--cbf-lag``; 0 by default) makes the
barrier h = sqrt(2 alpha (d - D + tau d_dot)) + d_dot: the closing speed is braked only
after tau at that speed (the reaction distance of a stopping-distance rule). Set to the
attitude loop's slowest time constant (``--cbf-lag attitude``,
:func:`~derg_ros.core.governor_constants.attitude_lag`, 0.181 s), it stands for the time the
thrust needs to tilt before the commanded braking acts (:func:`braking_barrier_bound`).

What this filter does not model is what the D-ERG's DSM accounts for: the attitude loop
behind the acceleration command (the thrust must first tilt: only the reaction time above
stands for it, and without a proof), and the motors' torque headroom.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.control import PSC_KD, PSC_KP
from derg_ros.core.navigation import NEIGHBOUR_VELOCITY, TUNING_DELTA
from derg_ros.core.peers.cbf import nominal_velocity_into
from derg_ros.core.projection import PROJECTION_HELD, nearest_point_into
from derg_ros.core.world import unit_offset, wall_clearance_at

BOX_ROWS = 6
"""Rows of the acceleration box (+-e_k^T a >= -a_b), written first."""
ROOT_FLOOR = 1e-9
"""[m/s] Smallest sqrt(2 alpha (d - D)) divided by: at the margin with a closing speed
the bound is then far beyond the box (the agent brakes as hard as the box allows)."""


@kernel
def braking_barrier_bound(distance: float, reach: float, closing: float,
                          tangential_sq: float, brake: float, gain: float,
                          lag: float) -> float:
    """b [m/s^2] of the condition n^T a >= b of the braking barrier with a reaction time
    tau, h = sqrt(2 alpha g) + d_dot with g = d - D + tau d_dot: the closing speed -d_dot
    can be braked to zero at the rate alpha, after tau at that speed, before d reaches D
    (tau = 0: Wang et al.'s barrier). With r = sqrt(2 alpha g), dh/dt =
    (1 + alpha tau / r) d_ddot + alpha d_dot / r, so dh/dt >= -gamma h reads
    n^T a >= (-gamma h - alpha d_dot / r) / (1 + alpha tau / r) - tangential_sq / d.
    Inside (g < 0) the root is taken with the sign of g, sgn(g) sqrt(2 alpha |g|) (same
    derivative), so h < 0 there and the condition pushes the agent back out (with the
    plain root an agent at rest inside would stay). d = ``distance``, D = ``reach`` [m],
    d_dot = ``closing`` [m/s], alpha = ``brake`` [m/s^2], gamma = ``gain`` [1/s],
    tau = ``lag`` [s] and ``tangential_sq`` = ||dv||^2 - d_dot^2 [m^2/s^2] (0 for a
    plane)."""
    gap = distance - reach + lag * closing
    root = np.sqrt(2.0 * brake * abs(gap))
    signed = root if gap >= 0.0 else -root
    floor = max(root, ROOT_FLOOR)
    return ((-gain * (signed + closing) - brake * closing / floor)
            / (1.0 + brake * lag / floor) - tangential_sq / max(distance, 1e-12))


@kernel
def box_floor(a_b: float, n_x: float, n_y: float, n_z: float) -> float:
    """min over the box |a_k| <= a_b of n^T a = -a_b ||n||_1 [m/s^2]: a row
    n^T a >= b with b at most this is implied by the box."""
    return -a_b * (abs(n_x) + abs(n_y) + abs(n_z))


@kernel
def _add_row(bounds: np.ndarray, normals: np.ndarray, j: int, bound: float, n_x: float,
             n_y: float, n_z: float, a_b: float) -> int:
    """Write n^T a >= ``bound`` at row j unless the box already implies it
    (:func:`box_floor`); the next free row."""
    if not bound > box_floor(a_b, n_x, n_y, n_z):
        return j
    normals[j, 0], normals[j, 1], normals[j, 2], bounds[j] = n_x, n_y, n_z, bound
    return j + 1


@kernel
def cbf_di_rows_into(p: np.ndarray, velocity: np.ndarray, walls: np.ndarray,
                     obstacles: np.ndarray, neighbours: np.ndarray, c: np.ndarray,
                     bounds: np.ndarray, normals: np.ndarray) -> int:
    """The acceleration box and the barrier conditions n_j^T a >= bounds[j] not implied by
    it, of the agent at ``p`` (3,) [m] moving at ``velocity`` (3,) [m/s] (world frame), in
    the rows :func:`~derg_ros.core.projection.nearest_point_into` reads; returns their count.
    ``neighbours`` hold the neighbours' shared positions and velocities
    (:data:`~derg_ros.core.navigation.NEIGHBOUR_COLUMNS`)."""
    a_b, gain, radius, lag = c[0]['accel_box'], c[0]['cbf_gain'], c[0]['radius'], c[0]['cbf_lag']
    j = 0
    for k in range(3):
        for sign in (1.0, -1.0):
            normals[j, 0], normals[j, 1], normals[j, 2] = 0.0, 0.0, 0.0
            normals[j, k] = sign
            bounds[j] = -a_b
            j += 1
    for w in range(walls.shape[0]):
        n_x, n_y, n_z = -walls[w, 0], -walls[w, 1], -walls[w, 2]
        closing = n_x * velocity[0] + n_y * velocity[1] + n_z * velocity[2]
        b = braking_barrier_bound(wall_clearance_at(p, walls[w], radius),
                                  c[0]['walls'][TUNING_DELTA], closing, 0.0, a_b, gain, lag)
        j = _add_row(bounds, normals, j, b, n_x, n_y, n_z, a_b)
    for o in range(obstacles.shape[0]):
        flat = obstacles[o, 4] > 0.5
        dist, n_x, n_y, n_z = unit_offset(p, obstacles[o], flat)
        v_z = 0.0 if flat else velocity[2]
        closing = n_x * velocity[0] + n_y * velocity[1] + n_z * v_z
        speed_sq = velocity[0] * velocity[0] + velocity[1] * velocity[1] + v_z * v_z
        b = braking_barrier_bound(dist, obstacles[o, 3] + radius
                                  + c[0]['obstacles'][TUNING_DELTA], closing,
                                  speed_sq - closing * closing, a_b, gain, lag)
        j = _add_row(bounds, normals, j, b, n_x, n_y, n_z, a_b)
    cylinder = c[0]['cylinder']
    for q in range(neighbours.shape[0]):
        if not neighbours[q, 3] > 0.5:
            continue
        dist, n_x, n_y, n_z = unit_offset(p, neighbours[q], cylinder)
        dv_x = velocity[0] - neighbours[q, NEIGHBOUR_VELOCITY]
        dv_y = velocity[1] - neighbours[q, NEIGHBOUR_VELOCITY + 1]
        dv_z = 0.0 if cylinder else velocity[2] - neighbours[q, NEIGHBOUR_VELOCITY + 2]
        closing = n_x * dv_x + n_y * dv_y + n_z * dv_z
        reach = 2.0 * radius + neighbours[q, 4] + c[0]['agents'][TUNING_DELTA]
        b = 0.5 * braking_barrier_bound(dist, reach, closing,
                                        dv_x * dv_x + dv_y * dv_y + dv_z * dv_z
                                        - closing * closing, 2.0 * a_b, gain, lag)
        j = _add_row(bounds, normals, j, b, n_x, n_y, n_z, a_b)
    return j


@kernel
def cbf_di_reference_into(p: np.ndarray, velocity: np.ndarray, goal: np.ndarray,
                          walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                          c: np.ndarray, out: np.ndarray, bounds: np.ndarray,
                          normals: np.ndarray) -> int:
    """The applied position reference p^v = p + (a* + K_D dp/dt) / K_P that makes the
    outer loop (12) command the CBF-QP's acceleration a*, into ``out`` (3,) [m; world];
    ``p``, ``velocity`` the agent's odometry (world frame). Returns the QP's
    ``PROJECTION_*`` code (``PROJECTION_HELD``: no acceleration in the box meets every
    barrier, and the agent brakes against the one most out of reach)."""
    k_p, k_d, a_b = c[0]['psc'][PSC_KP], c[0]['psc'][PSC_KD], c[0]['accel_box']
    speed = c[0]['nominal_speed']
    nominal_velocity_into(p, goal, speed, speed * k_d / k_p, out)
    for k in range(3):
        out[k] = k_d * (out[k] - velocity[k])          # a_nom
    count = cbf_di_rows_into(p, velocity, walls, obstacles, neighbours, c, bounds,
                             normals)
    code = nearest_point_into(out, bounds, normals, count, np.inf)
    if code == PROJECTION_HELD:      # no a in the box meets every barrier: brake hardest
        worst, excess = BOX_ROWS, -np.inf           # against the most infeasible one
        for j in range(BOX_ROWS, count):
            # how far the bound lies beyond the box's largest n^T a, -box_floor
            e = bounds[j] + box_floor(a_b, normals[j, 0], normals[j, 1], normals[j, 2])
            if e > excess:
                worst, excess = j, e
        for k in range(3):
            out[k] = a_b * np.sign(normals[worst, k]) if count > BOX_ROWS else 0.0
    for k in range(3):
        out[k] = p[k] + (out[k] + k_d * velocity[k]) / k_p
    return code
