"""The safety layers people use instead of the D-ERG, as reference filters with the
governor's interface (issue 18, docs/peers.md).

Each peer maps (state, applied reference, desired reference, world, neighbour data) to the
next applied reference, like Algorithm 1; the same PSC (12)-(15) and 12-state physics with
motor saturation then fly it. :func:`derg_ros.core.derg_step.reference_filter_step_into` picks
the filter from the constant vector, so the nodes and the batched simulator run every peer
through the same compiled call as the D-ERG.

- :mod:`~derg_ros.core.peers.cbf`: the single-integrator CBF-QP on the reference
  (Ames et al. 2017; Wang, Ames and Egerstedt 2017).
- :mod:`~derg_ros.core.peers.bvc`: Buffered Voronoi Cells (Zhou et al. 2017), the collision
  avoidance of the Crazyflie firmware.

The QPs are the least-distance problems min ||u - u_nom|| s.t. n_j^T u >= b_j with
b_j <= 0 that :func:`derg_ros.core.projection.project_step_into` solves exactly (the
governor's projection, tested against NNLS and against Clarabel through qpsolvers).
"""
