"""Figures in the style of the paper's Figs. 8-10: position, velocity, motor voltages, DSM."""

from __future__ import annotations

import gc
from dataclasses import fields, replace
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from derg_ros.config.scenario import Scenario  # noqa: E402
from derg_ros.core.model import POS, VEL  # noqa: E402
from derg_ros.sim.simulator import SimResult  # noqa: E402

AXES = ('x', 'y', 'z')
COLOURS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red')


def save_figure(fig: plt.Figure, path: Path, *, dpi: int = 110) -> Path:
    """Lay ``fig`` out, write it to ``path`` and free it; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    gc.collect()          # a figure's reference cycles, else freed only later: the
    return path           # figures of a long run grew the summary by ~40 MB each


PLOT_POINTS = 10_000
"""Most instants a figure draws: a longer series is drawn every k-th instant (a figure is
about 1,000 pixels wide; the runs of the paper's figures are not thinned)."""


def plotted(result: SimResult) -> SimResult:
    """``result`` at every k-th instant, at most :data:`PLOT_POINTS` of them (the figures
    of a long run need no more, and draw in bounded memory)."""
    step = -(-len(result.t) // PLOT_POINTS)
    if step <= 1:
        return result
    steps = len(result.t)

    def thin(value):                     # the per-instant arrays; per-agent ones as they are
        if isinstance(value, dict):
            return {k: thin(v) for k, v in value.items()}
        return value[::step] if np.ndim(value) and len(value) == steps else value

    return replace(result, **{f.name: thin(getattr(result, f.name)) for f in fields(result)})


def plot_agent(result: SimResult, scenario: Scenario, agent: int, path: Path) -> Path:
    """Four stacked panels for one agent, written to ``path`` (PNG)."""
    result = plotted(result)
    t = result.t
    x = result.x[:, agent]
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    for k in range(3):
        ax[0].plot(t, x[:, POS][:, k], color=COLOURS[k], label=f'{AXES[k]}')
        ax[0].plot(t, result.v[:, agent, k], color=COLOURS[k], ls='--', lw=0.9,
                   label=f'{AXES[k]}$^v$')
        ax[0].plot(t, result.r[:, agent, k], color=COLOURS[k], ls=':', lw=0.9,
                   label=f'{AXES[k]}$^r$')
    ax[0].set_ylabel('position [m]')
    ax[0].legend(ncol=3, fontsize=7, loc='upper right')
    for k in range(3):
        ax[1].plot(t, x[:, VEL][:, k], color=COLOURS[k], label=f'$\\dot {AXES[k]}$')
    ax[1].plot(t, np.linalg.norm(x[:, VEL], axis=-1), color='k', lw=1.2, label='speed')
    ax[1].set_ylabel('velocity [m/s]')
    ax[1].legend(ncol=4, fontsize=7, loc='upper right')
    for j in range(4):
        ax[2].plot(t, result.voltages[:, agent, j], color=COLOURS[j], lw=0.8, label=f'U{j + 1}')
    for lim in (scenario.vehicle.motor_voltage_min, scenario.vehicle.motor_voltage_max):
        ax[2].axhline(lim, color='k', ls='--', lw=0.8)
    ax[2].set_ylabel('motor voltage [V]')
    ax[2].legend(ncol=4, fontsize=7, loc='upper right')
    labels = {'dsm_s': r'$\Delta^s$', 'dsm_w': r'$\Delta^w$', 'dsm_o': r'$\Delta^o$',
              'dsm_a': r'$\Delta^a$', 'dsm_yaw': r'$\Delta^{s,\psi}$'}
    if scenario.governor:
        for key, label in labels.items():
            series = result.delta[key][:, agent]
            if np.any(np.isfinite(series)):
                ax[3].plot(t, series, lw=0.9, label=label)
        ax[3].plot(t, result.delta['delta'][:, agent], color='k', lw=1.4, label=r'$\Delta$')
        top = np.nanmax(np.where(np.isfinite(result.delta['delta'][:, agent]),
                                 result.delta['delta'][:, agent], np.nan))
        ax[3].set_ylim(-0.5, max(1.0, 2.0 * float(top)))
        ax[3].legend(ncol=6, fontsize=7, loc='upper right')
    else:
        ax[3].text(0.5, 0.5, 'governor off (v = r)', ha='center', transform=ax[3].transAxes)
    ax[3].axhline(0.0, color='k', lw=0.6)
    ax[3].set_ylabel('DSM')
    ax[3].set_xlabel('t [s]')
    strategy = scenario.erg.dsm if scenario.governor else 'no governor'
    fig.suptitle(f'{scenario.name}: agent {scenario.agents[agent].id} ({strategy})')
    return save_figure(fig, path)


def plot_xy(result: SimResult, scenario: Scenario, path: Path) -> Path:
    """Top view of every agent's path with the walls and obstacles (Fig. 10 style)."""
    result = plotted(result)
    fig, ax = plt.subplots(figsize=(7, 6))
    world = scenario.world
    for i in range(scenario.n_agents):
        ax.plot(result.x[:, i, 0], result.x[:, i, 1], lw=1.0, label=f'p agent {i + 1}')
        ax.plot(result.v[:, i, 0], result.v[:, i, 1], ls='--', lw=0.8)
        for goal in scenario.agents[i].goals:
            ax.plot(*goal.position[:2], marker='*' if not goal.admissible else 'o', ms=9,
                    color='tab:red' if not goal.admissible else 'tab:green')
    lo = np.min(result.x[:, :, :2], axis=(0, 1)) - 1.0
    hi = np.max(result.x[:, :, :2], axis=(0, 1)) + 1.0
    for n, d in zip(world.wall_normals, world.wall_offsets):
        if abs(n[2]) > 0.99:
            continue
        s = np.linspace(-20.0, 20.0, 2)
        tangent = np.array([-n[1], n[0]])
        base = n[:2] * d / max(np.dot(n[:2], n[:2]), 1e-12)
        ax.plot(base[0] + s * tangent[0], base[1] + s * tangent[1], 'k-', lw=2)
    for c, rad in zip(world.obstacle_centers, world.obstacle_radii):
        ax.add_patch(plt.Circle(c[:2], rad, color='grey', alpha=0.5))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'{scenario.name}: top view (solid p, dashed $p^v$; stars inadmissible goals)')
    return save_figure(fig, path)


def plot_pair_distances(result: SimResult, scenario: Scenario, path: Path) -> Path:
    """Smallest inter-agent distance over time against 2 R_a (Figs. 11-13)."""
    result = plotted(result)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(result.t, result.pair_distance, color='k', lw=1.0, label='min pair distance')
    ax.axhline(2.0 * scenario.vehicle.radius, color='tab:red', ls='--', label='$2 R_a$')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('distance [m]')
    ax.set_ylim(0.0, None)
    ax.legend(loc='upper right', fontsize=8)
    ax.set_title(f'{scenario.name}: closest pair of agents ({scenario.radio.policy})')
    return save_figure(fig, path)


def plot_snapshots_3d(result: SimResult, scenario: Scenario, path: Path,
                      times: list[float]) -> Path:
    """3-D snapshots of the swarm at ``times`` (Fig. 13 style), with trails."""
    cols = min(len(times), 3)
    rows = int(np.ceil(len(times) / cols))
    fig = plt.figure(figsize=(4.2 * cols, 3.8 * rows))
    p = result.x[:, :, :3]
    lo, hi = p.reshape(-1, 3).min(axis=0), p.reshape(-1, 3).max(axis=0)
    for j, t in enumerate(times):
        k = min(int(np.searchsorted(result.t, t)), len(result.t) - 1)   # any time base
        ax = fig.add_subplot(rows, cols, j + 1, projection='3d')
        start = max(0, int(np.searchsorted(result.t, result.t[k] - 3.0)))  # 3 s trails
        for i in range(scenario.n_agents):
            ax.plot(p[start:k + 1, i, 0], p[start:k + 1, i, 1], p[start:k + 1, i, 2], lw=0.6)
        ax.scatter(p[k, :, 0], p[k, :, 1], p[k, :, 2], s=25, c='k')
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1] - 0.5, hi[1] + 0.5)
        ax.set_zlim(lo[2], hi[2])
        ax.set_title(f't = {result.t[k]:.1f} s', fontsize=9)
        ax.set_xlabel('x')
        ax.set_ylabel('y')
        ax.set_zlabel('z')
    fig.suptitle(f'{scenario.name}: snapshots')
    return save_figure(fig, path, dpi=100)
