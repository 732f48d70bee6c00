"""Teleoperation by a wand (section 8.4.1): a rigid formation that follows the wand.

Each agent in teleop mode asks for p^r_i = p_wand + d_i, a fixed offset from the wand, and
yaws towards the wand. The yaw is taken from the agent's formation slot p^r_i, so a rigid
formation asks for a constant yaw per agent; the governor then deforms the formation near
walls, neighbours and saturation and restores it afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WAND_RATE = 100.0
"""Rate [Hz] at which a motion-capture wand pose is sampled (and published)."""


@dataclass(frozen=True)
class WandPath:
    """A scripted wand: waypoints (t_k, p_k), linear in between and held after the last."""

    times: np.ndarray
    """Strictly increasing waypoint times [s], (K,)."""
    positions: np.ndarray
    """Wand positions [m; world], (K, 3)."""

    def position_at(self, t: float | np.ndarray) -> np.ndarray:
        """Wand position at time(s) t, (..., 3)."""
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.times, self.positions[:, k]) for k in range(3)],
                        axis=-1)

    def sample_times(self, duration: float, rate: float = WAND_RATE) -> np.ndarray:
        """Times at which the wand is read over [0, duration) [s]."""
        return np.arange(0.0, duration, 1.0 / rate)


def yaw_towards(target: np.ndarray, position: np.ndarray, default: float = 0.0) -> np.ndarray:
    """Yaw [rad] that points the body x axis from ``position`` to ``target`` in the xy plane,
    (..., 3) -> (...); ``default`` where the two coincide in xy."""
    gap = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    planar = np.hypot(gap[..., 0], gap[..., 1])
    return np.where(planar > 1e-9, np.arctan2(gap[..., 1], gap[..., 0]), default)


def formation_references(wand: np.ndarray, offsets: np.ndarray,
                         face_wand: bool = True) -> np.ndarray:
    """Desired references r_i = (p_wand + d_i, psi_i) of a formation, (..., 3), (N, 3) ->
    (..., N, 4); psi_i points from the slot p_wand + d_i to the wand (0 when face_wand is
    off or the slot is above the wand)."""
    wand = np.asarray(wand, dtype=float)[..., None, :]
    slots = wand + offsets
    yaw = yaw_towards(wand, slots) if face_wand else np.zeros(slots.shape[:-1])
    return np.concatenate([slots, yaw[..., None]], axis=-1)
