"""Markers node: publishes ``/formation/markers`` (visualization_msgs/MarkerArray) for RViz/Foxglove.

Shows the vehicles, each follower's desired slot (from the commanded specification in its
status), the reference->follower links and the safety radius. Works on a live run and on a
replayed bag alike (it only listens to poses and statuses). It takes the newest pose/status of
every vehicle at ``rate`` Hz (wall clock) without running a callback per message, so watching a
fast lockstep run costs almost nothing.
"""

from __future__ import annotations

import sys
import time

from formation_ctrl import rosenv

rosenv.apply_defaults()

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from formation_ctrl import ros as rc
from formation_ctrl import shutdown
from formation_ctrl.markers import formation_markers
from formation_ctrl.slots import formation_geometry
from formation_ctrl.topics import MARKERS_TOPIC
from msg_defs.msg import FollowerStatus

LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # newest wins; matches any


def slot_of(status: FollowerStatus, refs: np.ndarray, own: np.ndarray) -> np.ndarray | None:
    """Desired position (3,) of a follower from its commanded spec and its reference poses."""
    c = status.commanded
    spec = np.array([[c.kind, c.distance, c.bearing, c.elevation, c.offset.x, c.offset.y,
                      c.offset.z]])
    try:
        geo = formation_geometry(np.array([c.kind]), spec, refs[None], own[None])
    except (ValueError, IndexError):
        return None
    return np.array([*geo["p_des"][0], own[2]])


class MarkersNode(Node):
    def __init__(self) -> None:
        super().__init__("markers")
        p = lambda *a: rc.declare(self, *a)  # noqa: E731
        self.references = list(p("references", ["leader"], "reference vehicles"))
        self.followers = list(p("followers", ["f1"], "follower vehicles"))
        self.safety = float(p("safety_distance", 0.0, "safety radius drawn (m), 0 = none"))
        self.period = 1.0 / float(p("rate", 10.0, "publish rate (Hz, wall clock)"))
        self.poses: dict[str, np.ndarray] = {}
        self.status: dict[str, FollowerStatus] = {}
        self.subs = [self.create_subscription(PoseStamped, rc.pose_topic(v),
                                              lambda m, v=v: self._pose(v, m), LATEST)
                     for v in self.references + self.followers]
        self.subs += [self.create_subscription(FollowerStatus, rc.status_topic(f),
                                               lambda m, f=f: self.status.__setitem__(f, m), LATEST)
                      for f in self.followers]
        self.pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, rc.DATA_QOS)

    def _pose(self, vehicle: str, msg: PoseStamped) -> None:
        self.poses[vehicle] = rc.pose_from_msg(msg)
        self.stamp = msg.header.stamp

    def publish(self) -> None:
        refs = {r: self.poses[r] for r in self.references if r in self.poses}
        followers = {f: self.poses[f] for f in self.followers if f in self.poses}
        if not followers:
            return
        slots = {}
        if len(refs) == len(self.references):
            stacked = np.stack(list(refs.values()))
            for f, pose in followers.items():
                if f in self.status:
                    slots[f] = slot_of(self.status[f], stacked, pose)
        out = MarkerArray()
        for m in formation_markers(refs, followers, slots, self.safety):
            marker = Marker()
            marker.header.frame_id, marker.header.stamp = rc.MAP_FRAME, self.stamp
            marker.ns, marker.id = m["ns"], m["id"]
            marker.type = getattr(Marker, m["type"])
            marker.action = Marker.ADD
            rc.fill_pose(marker.pose, np.asarray(m["pose"], float))
            marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in m["scale"])
            marker.color.r, marker.color.g, marker.color.b, marker.color.a = m["color"]
            marker.points = [Point(x=p[0], y=p[1], z=p[2]) for p in m["points"]]
            marker.text = m.get("text", "")
            out.markers.append(marker)
        self.pub.publish(out)


def main(argv: list[str] | None = None) -> int:
    def body(nodes: list) -> None:
        node = nodes[0]
        loop = rc.NodeLoop(nodes, node.subs)
        with shutdown.polled():
            while loop.running():
                start = time.monotonic()
                if loop.spin_once(0.0):     # the newest of each (depth 1), no wake per message
                    node.publish()
                time.sleep(max(0.0, node.period - (time.monotonic() - start)))  # publish rate

    return rc.run_nodes(argv, "markers", lambda nodes: nodes.append(MarkersNode()), body,
                        doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())
