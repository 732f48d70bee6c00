"""derg_run's children (derg_ros/nodes/graph_processes.py, ``Graph``): one child stopped
alone (the goal player before a landing) while the rest run on, and the whole graph's stop
still collecting every exit code."""

import sys
import time

import pytest

from derg_ros.nodes.graph_processes import Graph

pytestmark = pytest.mark.unit

SLEEPER = [sys.executable, '-c', 'import signal, time\n'
           'signal.signal(signal.SIGINT, lambda *a: exit(0))\ntime.sleep(30)']


def test_one_child_stops_alone_and_the_stop_collects_every_exit_code(tmp_path):
    graph = Graph(tmp_path, env=None)
    player = graph.start('derg_goal', SLEEPER)
    other = graph.start('sim_world', SLEEPER)
    time.sleep(0.5)                          # their SIGINT handler in place
    graph.stop_child('derg_goal', grace=5.0)
    assert player.poll() == 0 and other.poll() is None
    graph.stop_child('not_a_child')          # nothing to stop: nothing happens
    assert graph.stop(grace=5.0) == {'derg_goal': 0, 'sim_world': 0}
