"""The ROS glue of the nodes (rclpy), below every node of both packages: QoS profiles
(:mod:`~formation_ctrl.ros.qos`), the one event loop (:mod:`~formation_ctrl.ros.loop`), a node
process's life and parameters (:mod:`~formation_ctrl.ros.node`), the message adapters of the
follower's inputs (:mod:`~formation_ctrl.ros.adapters`).

A node uses it as one namespace, ``from formation_ctrl import ros as rc``: the names below, with
the topic names (:mod:`formation_ctrl.topics`), the stamp conversion and the pose/twist message
conversions (:mod:`formation_ctrl.bag.messages`) it needs beside them.
"""

from __future__ import annotations

from formation_ctrl.bag.messages import fill_pose, fill_twist, pose_from_msg, twist_from_msg
from formation_ctrl.ros.loop import SERVICE_POLL, STOP_POLL, NodeLoop
from formation_ctrl.ros.node import (
                                     MAP_FRAME,
                                     RECORDER_NODE,
                                     WORLD_NODE,
                                     declare,
                                     declare_specs,
                                     from_raw,
                                     message_class,
                                     run_nodes,
                                     scenario_time,
                                     step_stamp,
                                     wants_help,
                                     writers_matched,
)
from formation_ctrl.ros.qos import (
                                     CONTROL_QOS,
                                     DATA_DEPTH,
                                     DATA_QOS,
                                     DEFAULT_RELIABILITY,
                                     LATCHED_QOS,
                                     QOS_RELIABILITY,
                                     READY_QOS,
                                     control_qos,
)
from formation_ctrl.stamps import stamp_ns
from formation_ctrl.topics import (
                                     CLOCK_TOPIC,
                                     MARKERS_TOPIC,
                                     READY_TOPIC,
                                     RECORDER_PROGRESS_TOPIC,
                                     RUN_INFO_TOPIC,
                                     SUMMARY_TOPIC,
                                     TIME_ORIGIN_TOPIC,
                                     neighbors_topic,
                                     odom_topic,
                                     pose_topic,
                                     status_topic,
)

__all__ = ["CLOCK_TOPIC", "CONTROL_QOS", "DATA_DEPTH", "DATA_QOS", "DEFAULT_RELIABILITY",
           "LATCHED_QOS", "MAP_FRAME", "MARKERS_TOPIC", "QOS_RELIABILITY", "READY_QOS",
           "READY_TOPIC", "RECORDER_NODE", "RECORDER_PROGRESS_TOPIC", "RUN_INFO_TOPIC", "SERVICE_POLL",
           "STOP_POLL", "SUMMARY_TOPIC", "TIME_ORIGIN_TOPIC", "WORLD_NODE", "NodeLoop",
           "control_qos", "declare", "declare_specs", "fill_pose", "fill_twist", "from_raw",
           "message_class", "neighbors_topic", "odom_topic", "pose_from_msg",
           "pose_topic", "run_nodes", "scenario_time", "stamp_ns", "status_topic", "step_stamp",
           "twist_from_msg", "wants_help", "writers_matched"]
