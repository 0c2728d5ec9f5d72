"""Virtual-leader node: publishes the poses of VL1 and VL2 (seed 001) on ``/vl1/pose``, ``/vl2/pose``.

Driven by ``/clock``: for every world step it publishes both virtual leaders at that step's time,
stamped with the clock stamp, so lockstep followers find all their inputs for step k and a
lockstep run equals the offline one. The motion is the scenario's (``virtual_leaders`` section).

The formation can be moved and rotated at runtime through the parameters ``offset_x``,
``offset_y``, ``offset_z`` (m, map) and ``rotation`` (rad, about VL1, CCW): the published motion is
the scenario's, translated by the offset and with the VL1→VL2 baseline turned by the rotation.
Changes are rate-limited (``max_offset_rate`` m/s, ``max_rotation_rate`` rad/s), because the
followers differentiate these poses: a step would be a velocity impulse. The formation is reshaped
through each follower's own ``spec.*`` parameters (distance/angle from VL1), which keeps every
constraint on its own vehicle.
"""

from __future__ import annotations

import math
import sys

from formation_ctrl import rosenv

rosenv.apply_defaults()

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from formation_ctrl import ros as rc
from formation_ctrl.pose import euler_to_quat, quat_to_euler
from sim_world.scenario import ScenarioError, WorldBuilderError, build_setup

TRANSFORM_PARAMS = ("offset_x", "offset_y", "offset_z", "rotation")


def transform_poses(poses: np.ndarray, offset: np.ndarray, rotation: float) -> np.ndarray:
    """VL poses ``(2, 7)`` translated by ``offset`` (3,) and turned by ``rotation`` about VL1."""
    if rotation == 0.0 and not offset.any():
        return poses
    out = poses.copy()
    c, s = math.cos(rotation), math.sin(rotation)
    rel = poses[1, :2] - poses[0, :2]
    out[:, :3] += offset
    out[1, :2] = poses[0, :2] + offset[:2] + np.array([c * rel[0] - s * rel[1],
                                                      s * rel[0] + c * rel[1]])
    euler = quat_to_euler(poses[:, 3:7])
    out[:, 3:7] = euler_to_quat(euler[:, 0], euler[:, 1], euler[:, 2] + rotation)
    return out


class VirtualLeadersNode(Node):
    def __init__(self) -> None:
        super().__init__("virtual_leaders")
        p = lambda *a: rc.declare(self, *a)  # noqa: E731
        scenario = p("scenario", "hexagon", "scenario name or path (virtual_leader scheme)")
        preset = p("preset", "", "scenario preset ('' = default)")
        self.max_offset_rate = p("max_offset_rate", 1.0, "rate limit of offset changes (m/s)")
        self.max_rotation_rate = p("max_rotation_rate", 0.2, "rate limit of rotation changes (rad/s)")
        self.target = {name: p(name, 0.0, "formation offset (m, map)" if name != "rotation"
                               else "formation rotation about VL1 (rad)") for name in TRANSFORM_PARAMS}
        self.setup = build_setup(scenario, preset or None)
        if self.setup.reference_source is None:
            raise ScenarioError(f"scenario '{scenario}' has no virtual leaders "
                                f"(scheme {self.setup.scenario['scheme']})")
        self.motion = self.setup.reference_source
        self.current = dict(self.target)
        self.last_t: float | None = None
        self.pubs = [self.create_publisher(PoseStamped, rc.pose_topic(name), rc.DATA_QOS)
                     for name in self.setup.reference_names]
        self.clock_sub = self.create_subscription(Clock, "/clock", self._on_clock,  # every step
                                                  rc.control_qos("reliable"))
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name in TRANSFORM_PARAMS:
                value = param.value
                if not isinstance(value, float) or not math.isfinite(value):
                    return SetParametersResult(successful=False,
                                               reason=f"parameter '{param.name}': finite float required")
        for param in params:
            if param.name in TRANSFORM_PARAMS:
                self.target[param.name] = float(param.value)
        return SetParametersResult(successful=True)

    def _advance_transform(self, t: float) -> None:
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        for name in TRANSFORM_PARAMS:
            limit = (self.max_rotation_rate if name == "rotation" else self.max_offset_rate) * dt
            gap = self.target[name] - self.current[name]
            self.current[name] += max(-limit, min(limit, gap))

    def _on_clock(self, msg: Clock) -> None:
        ns = rc.stamp_ns(msg.clock)
        t = rc.scenario_time(msg.clock, self.setup.t_start, self.setup.dt)
        self._advance_transform(t)
        offset = np.array([self.current["offset_x"], self.current["offset_y"],
                           self.current["offset_z"]])
        poses = transform_poses(self.motion.poses(t), offset, self.current["rotation"])
        stamp = rc.step_stamp(ns, 1)
        for pub, pose in zip(self.pubs, poses):
            out = PoseStamped()
            out.header.stamp, out.header.frame_id = stamp, rc.MAP_FRAME
            rc.fill_pose(out.pose, pose)
            pub.publish(out)


def main(argv: list[str] | None = None) -> int:
    return rc.run_nodes(argv, "virtual_leaders", lambda nodes: nodes.append(VirtualLeadersNode()),
                        lambda nodes: rc.NodeLoop(nodes, [nodes[0].clock_sub]).spin(),
                        (ScenarioError,), doc=__doc__, failures=(WorldBuilderError,))


if __name__ == "__main__":
    sys.exit(main())
