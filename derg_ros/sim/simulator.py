"""Offline closed-loop simulator: governor (Algorithm 1) -> PSC (12)-(15) -> physics (3).

Batched over M independent worlds of N agents: the state is one (M, N, 12) array. Per
period dt (500 Hz): read r(t); the radio model delivers neighbour data (100 Hz, delayed,
lossy, range-limited); one governor step per agent gives v; the PSC turns (x, v) into motor
voltages; RK4 integrates the clamped-voltage physics over dt. The same core functions run
in the ROS nodes, and the governor is not rewritten here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from derg_ros.config.plant import IdentifiedPlant
from derg_ros.config.scenario import Scenario
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import hover_state
from derg_ros.core.verdicts import REST_WINDOW
from derg_ros.core.world import World
from derg_ros.design.store import designed_governor
from derg_ros.radio.link import RadioParams
from derg_ros.sim.batch import (
    ARRIVAL_EVERY,
    DSM_KEYS,
    PROGRESS_EVERY,
    RETIRE_EVERY,
    BatchRun,
    Recording,
    Teleport,
    first_steps_at_or_after,
)
from derg_ros.sim.stats import BatchStats

if TYPE_CHECKING:
    from derg_ros.sim.faults import FaultInjection


@dataclass
class SimResult:
    """Recorded trajectories of one world, every governor period. T steps, N agents."""

    t: np.ndarray
    """Time [s], (T,)."""
    x: np.ndarray
    """State at t, (T, N, 12)."""
    v: np.ndarray
    """Applied reference used over [t, t + dt), (T, N, 4)."""
    r: np.ndarray
    """Desired reference at t, (T, N, 4)."""
    voltages: np.ndarray
    """Commanded (unclamped) motor voltages [V], (T, N, 4)."""
    thrust: np.ndarray
    """Commanded total thrust [N], (T, N)."""
    delta: dict[str, np.ndarray]
    """DSM terms delta, dsm_s, dsm_w, dsm_o, dsm_a, dsm_yaw, each (T, N)."""
    unstable: np.ndarray
    """Per agent, ever unstable (:func:`~derg_ros.core.instability.unstable_now`), (N,)."""
    crashed: np.ndarray
    """Per agent, frozen after flipping, (N,)."""
    pair_distance: np.ndarray
    """Smallest distance between two agents' positions at each step [m] (xy for
    cylindrical agents), (T,); +inf with one agent."""
    held: np.ndarray
    """Steps where an agent held v because of stale neighbour data, (T, N)."""
    u_limits: tuple[float, float] | None = None
    """[U_min, U_max] [V] of the vehicles flown, what a saturated step is judged against:
    an identified plant's own (None: the scenario's vehicle, the paper's model)."""
    plant: str = 'paper'
    """The plant flown (:func:`~derg_ros.config.plant.parse_plant`'s name)."""


def simulate_batch(x0: np.ndarray, v0: np.ndarray,
                   reference_at: Callable[[float], np.ndarray], switch_times: np.ndarray,
                   world: World, gov: Governor, duration: float, *,
                   radio: RadioParams | None = None, governor_on: bool = True,
                   record: bool = False,
                   retire_arrived: bool = False,
                   progress: Callable[[int, int], None] | None = None,
                   faults: FaultInjection | None = None,
                   teleports: Sequence[Teleport] = (),
                   reanchor: bool = False,
                   plant: IdentifiedPlant | None = None
                   ) -> tuple[BatchStats, dict | None]:
    """Closed loop of M worlds x N agents from hover; returns running stats (+ records).

    Parameters
    ----------
    x0, v0 : (M, N, 12) initial states and (M, N, 4) initial references.
    reference_at : t -> (M, N, 4) desired references; evaluated at 0 and at switch times.
    switch_times : times [s] at which the references change.
    world : walls and obstacles; obstacle arrays may lead with (M, 1) for per-world layouts.
    gov : governor constants (``agent_constraints`` decides whether (37)-(38) apply).
    radio : neighbour data delivery; None is the ideal, fresh, unlimited radio.
    governor_on : False applies v = r (no ERG).
    record : keep every step of every quantity (for plots and summaries).
    retire_arrived : every :data:`~derg_ros.sim.batch.RETIRE_EVERY` steps after the last
        switch, worlds whose agents have all arrived (within
        :data:`~derg_ros.sim.batch.ARRIVED_ERROR` of their goals, slower than
        :data:`~derg_ros.sim.batch.ARRIVED_SPEED`) leave the batch with their statistics
        as they stand, and the rest run on without them (a campaign's worlds are
        independent, so the others' results do not change; only the random packet-loss
        draws, if any, are reassigned). Their final error and speed are those at the
        check, within the arrival tolerances of their values at the horizon. Not with
        ``record``.
    progress : called as ``progress(steps_done, steps)`` every
        :data:`~derg_ros.sim.batch.PROGRESS_EVERY` steps and at the end (a progress bar;
        never changes the run).
    faults : model errors, odometry faults, wind and stopped governors injected into the
        plant and the sensors (:class:`derg_ros.sim.faults.FaultInjection`); None: the paper's
        perfect model.
    teleports : vehicles moved by hand (a reset, a restarted simulator): each
        :class:`~derg_ros.sim.batch.Teleport` shifts the states at its time, v untouched.
    reanchor : derg_agent's re-anchor of v at a state confirmed outside the certified set
        of v (:class:`~derg_ros.core.reanchor.BatchReanchor`); governed flight never leaves the
        set, so only runs with teleports or faults can differ.
    plant : the vehicles flown: an identified plant (:func:`derg_ros.config.plant.parse_plant`)
        instead of the governor's own model (None: the paper's). The governor and the PSC
        keep the design they were given; only the vehicles change.
    """
    if record and retire_arrived:
        raise ValueError('retire_arrived needs record=False: retired worlds stop recording')
    run = BatchRun(x0, v0, reference_at, world, gov, radio=radio, governor_on=governor_on,
                   faults=faults, reanchor=reanchor, plant=plant)
    steps = int(round(duration / gov.erg.dt))
    rec = Recording(steps, *x0.shape[:2]) if record else None
    last_switch = float(np.max(switch_times)) if len(switch_times) else 0.0
    switch_steps = set(first_steps_at_or_after(switch_times, gov.erg.dt).tolist())
    teleport_steps = {int(round(j.t / gov.erg.dt)): j for j in teleports}
    rest_from = steps - int(round(REST_WINDOW / gov.erg.dt))   # the last second's steps
    for k in range(steps):
        t = k * gov.erg.dt
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress(k, steps)
        if k in switch_steps:
            run.switch_references(t)
        if retire_arrived and k % RETIRE_EVERY == 0 and t > last_switch:
            if not run.retire_arrived():
                break
        if k % ARRIVAL_EVERY == 0 and t > last_switch:
            run.note_arrivals(t)
        run.step(k, t, rec, teleport_steps.get(k), late=k >= rest_from)
    if progress is not None:
        progress(steps, steps)
    return run.final_stats(), None if rec is None else rec.arrays


def simulate(scenario: Scenario, governor: Governor | None = None,
             radio: RadioParams | None = None, *,
             progress: Callable[[int, int], None] | None = None,
             plant: IdentifiedPlant | None = None) -> SimResult:
    """Run one scenario in closed loop; ``scenario.governor = False`` applies v = r.
    ``progress`` and ``plant``: as for :func:`simulate_batch`."""
    n = scenario.n_agents
    gov = governor or designed_governor(scenario.vehicle, scenario.gains, scenario.erg,
                               agent_constraints=n > 1,
                               agents_are_cylinders=scenario.agents_are_cylinders,
                               reference_filter=scenario.reference_filter)
    v0 = scenario.initial_references()[None]
    x0 = hover_state(v0[..., :3], v0[..., 3])
    stats, rec = simulate_batch(
        x0, v0, lambda t: scenario.reference_at(t)[None], scenario.goal_times(),
        scenario.world, gov, scenario.duration, radio=radio or scenario.radio,
        governor_on=scenario.governor, record=True, progress=progress, plant=plant)
    steps = rec['x'].shape[0]
    return SimResult(
        t=np.arange(steps) * scenario.erg.dt, x=rec['x'][:, 0], v=rec['v'][:, 0],
        r=rec['r'][:, 0], voltages=rec['u'][:, 0], thrust=rec['thrust'][:, 0],
        delta={k: rec[k][:, 0] for k in DSM_KEYS}, unstable=stats.unstable[0],
        crashed=stats.crashed[0], pair_distance=rec['pair_distance'][:, 0],
        held=rec['held'][:, 0],
        u_limits=None if plant is None else plant.u_limits,
        plant='paper' if plant is None else plant.name)
