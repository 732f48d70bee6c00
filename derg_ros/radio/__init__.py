"""The Crazyflie radio as the agents see it: the link (:mod:`~derg_ros.radio.link`),
the channel that delivers packets (:mod:`~derg_ros.radio.channel`), the receiving agent's
table of what it heard (:mod:`~derg_ros.radio.neighbour_table`) and its rules on it
(:mod:`~derg_ros.radio.receiver`).

May import: :mod:`derg_ros.core`.
"""
