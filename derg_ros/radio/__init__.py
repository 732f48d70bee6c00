"""The Crazyflie radio as the agents see it: the link (:mod:`~derg_ros.radio.link`),
the channel that delivers packets (:mod:`~derg_ros.radio.channel`) and what the
receiving agent makes of them (:mod:`~derg_ros.radio.receiver`).

May import: :mod:`derg_ros.core`.
"""
