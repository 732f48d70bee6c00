"""The offline batched simulator: one compiled period of the closed loop
(:mod:`~derg_ros.sim.closed_loop`, its records :mod:`~derg_ros.sim.step_records`), a
batch in flight (:mod:`~derg_ros.sim.batch`), its statistics
(:mod:`~derg_ros.sim.stats`), the simulator, the fault models, the summary metrics, and
derg_sim's outputs and figures.

May import: the layers below it (core, radio, config, design, runtime).
"""
