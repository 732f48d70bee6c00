"""The offline command lines and what only they use: ``derg_sim``, ``derg_design``,
``derg_fuzz``, the Fig. 8 reproduction, the Fig. 12 search, and the summary of a
graph run's MCAP log.

May import: every layer below it (core, radio, config, design, runtime, sim,
campaign) and derg_msgs_py.
"""
