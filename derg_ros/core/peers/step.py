"""One step of a peer reference filter of :mod:`derg_ros.core.peers` (CBF, BVC, second-order
CBF) behind the governor's interface and ``OUT_*`` row, compiled; the filters' kernel codes."""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.derg_step import (
    OUT_DELTA,
    OUT_PROJECTION,
    OUT_RHO,
    OUT_V,
    inputs_finite,
)
from derg_ros.core.peers.bvc import bvc_reference_into
from derg_ros.core.peers.cbf import cbf_si_velocity_into
from derg_ros.core.peers.cbf_di import BOX_ROWS, cbf_di_reference_into
from derg_ros.core.projection import PROJECTION_HELD

FILTER_DERG, FILTER_NF, FILTER_CBF_SI, FILTER_BVC, FILTER_CBF_DI, FILTER_ORCA = range(6)
"""The kernel's codes of :data:`~derg_ros.core.params.FILTERS` (``FILTER_CODES``). ORCA's
references are computed in Python (:mod:`derg_ros.core.peers.orca`); in the kernel its code
holds v."""


PEER_ROWS = BOX_ROWS
"""Constraint rows a peer writes beyond one per wall, obstacle and neighbour slot (the
second-order CBF's acceleration box): the scratch of a step has this many more."""


@kernel
def peer_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                   walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                   c: np.ndarray, h: float, out: np.ndarray, cons_h: np.ndarray,
                   cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray) -> None:
    """One step of a peer filter of :mod:`derg_ros.core.peers` with the governor's interface
    and ``OUT_*`` row: ``OUT_V`` the next applied reference, ``OUT_RHO`` its velocity
    [m/s], ``OUT_PROJECTION`` the QP's code, the DSM columns NaN (a peer has none) and
    ``OUT_DELTA`` 1 (0 where it held). Bad input (non-finite state or goal) or ``hold``
    (stale neighbour data) holds v, as the D-ERG does. The yaw reference is the goal's.
    An unknown code holds v and reports ``PROJECTION_HELD``."""
    code = c[0]['filter']
    out[:] = np.nan
    finite = inputs_finite(x, r, hold)
    for k in range(4):
        out[OUT_V + k] = v[k]
    out[OUT_RHO:OUT_RHO + 4] = 0.0
    out[OUT_DELTA] = 0.0
    out[OUT_PROJECTION] = 0.0
    if not finite:
        return
    velocity = out[OUT_RHO:OUT_RHO + 3]
    if code == FILTER_CBF_SI:
        out[OUT_PROJECTION] = cbf_si_velocity_into(v[0:3], r[0:3], walls, obstacles,
                                                   neighbours, c, velocity, cons_h,
                                                   cons_n, cons_m, cons_s)
        for k in range(3):
            out[OUT_V + k] = v[k] + velocity[k] * h
    elif code == FILTER_BVC:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = bvc_reference_into(x[0:3], v[0:3], r[0:3], walls, obstacles,
                                                 neighbours, c, h, nxt, cons_h, cons_n,
                                                 cons_m, cons_s)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    elif code == FILTER_CBF_DI:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = cbf_di_reference_into(x[0:3], x[6:9], r[0:3], walls,
                                                    obstacles, neighbours, c, nxt, cons_h,
                                                    cons_n)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    else:
        out[OUT_PROJECTION] = PROJECTION_HELD
        return
    out[OUT_DELTA] = 1.0
    out[OUT_V + 3] = r[3]
