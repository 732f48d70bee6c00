"""The offline batched simulator: one compiled period of the closed loop
(:mod:`~derg_ros.sim.closed_loop`), the simulator, the fault models, the summary
metrics, and derg_sim's outputs and figures.

May import: the layers below it (core, radio, config, design, runtime).
"""
