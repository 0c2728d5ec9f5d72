"""``ros2 launch formation_ctrl follower.launch.py vehicle:=f1 vehicle_class:=diff_drive ...``:
one follower on a real robot (node ``/<vehicle>/follower``) behind a leader whose pose it hears.

A thin adapter: the node's parameters and remappings come from
:func:`formation_ctrl.cli.robot_launch.follower_launch` (vehicle class, slot, the leader's and
the own pose's topic and message type, the command's, the frame); arguments and their defaults:
:data:`formation_ctrl.cli.robot_launch.LAUNCH_ARGUMENTS` (``--show-args``). ``launch`` and
``launch_ros`` are imported only when the file is launched. A bad argument ends the launch with
one line naming it.

    ros2 launch formation_ctrl follower.launch.py vehicle:=tb2 vehicle_class:=diff_drive \\
        slot:='[-1.0, 0.0]' slot_kind:=path leader_topic:=/tb1/odom leader_type:=Odometry \\
        pose_topic:=/tb2/odom pose_type:=Odometry frame:=odom cmd_topic:=/tb2/cmd_vel
"""

from __future__ import annotations


def _follower(context, *_args, **_kwargs) -> list:
    """The follower node of the arguments (launch time); its exit ends the launch."""
    from launch.actions import LogInfo, Shutdown
    from launch_ros.actions import Node

    from formation_ctrl.cli.robot_launch import PACKAGE, follower_launch
    from formation_ctrl.params import ParameterError
    from formation_ctrl.vehicle_class import VehicleClassError
    try:
        spec = follower_launch(dict(context.launch_configurations))
    except (ParameterError, VehicleClassError) as err:
        return [LogInfo(msg=f"follower.launch.py: {err}"), Shutdown(reason=str(err))]
    parameters = [spec.parameters] + ([spec.params_file] if spec.params_file else [])
    return [Node(package=PACKAGE, executable="follower", name="follower",
                 namespace=spec.namespace, parameters=parameters, remappings=spec.remappings,
                 output="screen", on_exit=[Shutdown(reason=f"{spec.fqn} finished")])]


def generate_launch_description():
    """The launch arguments, then the follower built from them."""
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from formation_ctrl.cli.robot_launch import LAUNCH_ARGUMENTS
    from launch import LaunchDescription
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=help_text)
         for name, (default, help_text) in LAUNCH_ARGUMENTS.items()]
        + [OpaqueFunction(function=_follower)])
