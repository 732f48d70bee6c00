"""The offline ERG design, Algorithm 1 lines 1-4: the Lyapunov matrices and thresholds
(:mod:`~derg_ros.design.offline`, with the solvers), their checks in the full
loop (:mod:`~derg_ros.design.verification`), and the shipped designs
(:mod:`~derg_ros.design.store`, which also builds a governor with its design).

May import: :mod:`derg_ros.core`, :mod:`derg_ros.radio`, :mod:`derg_ros.config`.
"""
