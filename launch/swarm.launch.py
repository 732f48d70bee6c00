"""A swarm graph for a scenario under ``ros2 launch`` (a full ROS 2 Jazzy install):
sim_world, radio_bridge (swarms), the agents, the goal player or scripted wand, and the
recorder, the same processes with the same parameters as ``derg_run`` starts
(:func:`derg_ros.nodes.graph_spec.graph_nodes`, one list for both).

    ros2 launch derg_ros swarm.launch.py [scenario:=scenarios/fig13.yaml]
        [layout:=single|process] [record:=derg_launch.mcap] [record_states:=full|radio]

``scenario`` is a path, absolute or relative to share/derg_ros/config. Unlike derg_run it
starts every process at once (the players wait for their readers) and writes no summary;
``derg_run`` is the tool for recorded, summarised runs. Run ``ros2 run derg_ros derg_warm``
once after the build, so that no node compiles at its start.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    'scenario': ('scenarios/fig13.yaml',
                 'scenario YAML, absolute or relative to share/derg_ros/config'),
    'layout': ('single', 'single: every agent in one derg_swarm process; process: one '
                         'derg_agent process per agent'),
    'record': ('derg_launch.mcap', 'MCAP file the recorder writes'),
    'record_states': ('full', "full: odometry and p^v at 500 Hz; radio: at the radio's rate"),
}
"""Launch argument -> (default, description)."""


def swarm_nodes(context, *_args, **_kwargs):
    """The graph's processes as launch_ros Node actions, once the arguments are known."""
    from pathlib import Path

    from derg_ros.config.scenario import load_scenario
    from derg_ros.nodes.graph_spec import graph_nodes
    from derg_ros.nodes.parameters import resolve_config

    def value(name):
        return LaunchConfiguration(name).perform(context)
    path = resolve_config(value('scenario')).resolve()
    specs = graph_nodes(load_scenario(path), path, layout=value('layout'),
                        record=Path(value('record')).resolve(),
                        record_states=value('record_states'))
    return [Node(**spec.launch_arguments()) for spec in specs]


def generate_launch_description():
    """The launch arguments, then the nodes."""
    declared = [DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()]
    return LaunchDescription([*declared, OpaqueFunction(function=swarm_nodes)])
