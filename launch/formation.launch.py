"""``ros2 launch formation_ctrl formation.launch.py scenario:=v_shape``: a formation run on a
ROS 2 Jazzy install (the world, one follower per vehicle, the virtual leaders where the scenario
has them, the markers and the recorder); it ends when the run is complete (the recorder, or
without one the world, exits).

A thin adapter: the nodes and their parameters come from
:func:`sim_world.cli.launch_specs.node_specs`, the same function formation-run starts its
processes from. Arguments: :data:`sim_world.cli.launch_specs.LAUNCH_ARGUMENTS`
(``ros2 launch formation_ctrl formation.launch.py --show-args``). ``launch`` and ``launch_ros``
are imported only when the file is launched.
"""

from __future__ import annotations


def _nodes(context, *_args, **_kwargs) -> list:
    """One launch_ros ``Node`` per node specification of the scenario (launch time); the exit
    of the final node (recorder, else world) shuts the launch down, as formation-run stops."""
    from launch.actions import Shutdown
    from launch_ros.actions import Node

    from sim_world.cli.launch_specs import PACKAGE, final_node, launch_options, node_specs
    setup, options = launch_options(dict(context.launch_configurations))
    specs = node_specs(setup, options)
    last = final_node(specs)
    return [Node(package=PACKAGE, executable=spec.executable, name=spec.name,
                 namespace=spec.namespace or None, parameters=[spec.parameters], output="screen",
                 on_exit=[Shutdown(reason=f"{spec.fqn} finished")] if spec is last else None)
            for spec in specs]


def generate_launch_description():
    """The launch arguments, then the nodes built from them."""
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from launch import LaunchDescription
    from sim_world.cli.launch_specs import LAUNCH_ARGUMENTS
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=help_text)
         for name, (default, help_text) in LAUNCH_ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
