"""The paper's mathematics, one module a section: the vehicle model and its motor map,
the pre-stabilizing controller, the world, the navigation field, the dynamic safety
margins, the projection, the governor step (Algorithm 1) and its constants, the
peers' filters (:mod:`derg_ros.core.peers`), the plausibility rules and the
verdicts; the typed records of the configuration (:mod:`~derg_ros.core.params`)
and the compiled-kernel helpers (:mod:`~derg_ros.core.compiled`).

May import: numpy, numba and scipy only; nothing else of derg_ros. The core reads
no file and runs no solver: the offline design is passed in
(:class:`~derg_ros.core.params.ErgDesign`, made by :mod:`derg_ros.design`).
"""
