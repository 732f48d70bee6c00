"""One agent streamed at a wall by each reference filter, on the 12-state physics.

Run: .venv/bin/python scripts/peers_wall.py [--gains 1,2,5,10,20]

The agent starts at x = -1 m and is sent to x = 6 m; the wall is x <= 2 m. Prints, per
filter, how far the vehicle went past the wall margin (the smallest wall clearance of (8),
negative past it), the saturated share of its steps and its final position; then the same
for the CBF-QPs over the class-K gains gamma of ``--gains``, and for cbf_di with the
attitude loop's reaction time tau (``--cbf-lag attitude``) over the same gains
(docs/peers.md, "One agent streamed at a wall"). ORCA flies it with cylinder agents (it
is planar); the others with spheres, as in Table 2.
"""

from __future__ import annotations

import argparse

import numpy as np

from derg_ros.config.files import config_dir
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.governor_constants import attitude_lag
from derg_ros.core.model import hover_state
from derg_ros.core.params import FILTERS, ErgParams, FilterParams
from derg_ros.core.world import World
from derg_ros.design.store import designed_governor
from derg_ros.sim.simulator import simulate_batch

WALL = 2.0
START, GOAL = -1.0, 6.0


def fly(name: str, gain: float = 5.0, seconds: float = 6.0, lag: float = 0.0
        ) -> tuple[float, float, float]:
    """(smallest wall clearance [m], saturated share, final x [m]) of one flight."""
    vehicle, gains = load_vehicle_config(config_dir() / 'crazyflie.yaml')
    gov = designed_governor(vehicle, gains, ErgParams(dsm='opt_inv', kappa_s=6.0, s_a=0.5),
                            agent_constraints=True, agents_are_cylinders=name == 'orca',
                            reference_filter=FilterParams(name, cbf_gain=gain, cbf_lag=lag))
    world = World(np.array([[1.0, 0.0, 0.0]]), np.array([WALL]), np.zeros((0, 3)),
                  np.zeros(0), np.zeros(0, bool))
    starts = np.array([[[START, 0.0, 1.0]]])
    r = np.array([[[GOAL, 0.0, 1.0, 0.0]]])
    stats, rec = simulate_batch(hover_state(starts),
                                np.concatenate([starts, np.zeros((1, 1, 1))], -1),
                                lambda t: r, np.array([0.0]), world, gov, seconds, record=True)
    share = stats.saturated_steps[0] / max(stats.agent_steps[0], 1)
    return float(stats.min_wall_clearance[0]), float(share), float(rec['x'][-1, 0, 0, 0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--gains', default='1,2,5,10,20',
                        help='comma-separated gamma [1/s] for the CBF-QP sweep')
    args = parser.parse_args()
    vehicle, gains = load_vehicle_config(config_dir() / 'crazyflie.yaml')
    tau = attitude_lag(vehicle, gains)
    print(f'{"filter":<8} {"gamma":>6} {"tau [s]":>8} {"min wall clearance [m]":>23} '
          f'{"saturated":>10} {"final x [m]":>12}')

    def row(name: str, gain: float = 5.0, lag: float = 0.0) -> None:
        clearance, share, final = fly(name, gain, lag=lag)
        print(f'{name:<8} {gain:>6g} {lag:>8.3f} {clearance:>23.3f} {share:>10.4f} '
              f'{final:>12.3f}')

    for name in (f for f in FILTERS if f != 'nf'):
        row(name)
    for name in ('cbf_si', 'cbf_di'):
        for gain in (float(g) for g in args.gains.split(',')):
            row(name, gain)
    for gain in (float(g) for g in args.gains.split(',')):   # cbf_di with a reaction time
        row('cbf_di', gain, tau)


if __name__ == '__main__':
    main()
