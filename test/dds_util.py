"""Helpers for the integration tests that start real node processes over DDS (loopback only)."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
_domains = itertools.count(1)


def private_env(**extra: str) -> dict[str, str]:
    """Environment for a child run: loopback discovery and a domain of its own (1..99, unique)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(100 + (os.getpid() + next(_domains)) % 100)
    env.update(extra)
    return env


def formation_run(*args: str, env: dict[str, str] | None = None, timeout: float = 120.0
                  ) -> subprocess.CompletedProcess:
    """Run ``formation-run`` with the given arguments; returns the completed process."""
    return subprocess.run([str(BIN / "formation-run"), "--quiet", *args], env=env or private_env(),
                          capture_output=True, text=True, timeout=timeout)


def read_bag(bag: Path) -> dict[str, list]:
    """topic -> list of (stamp_ns, deserialized message) of a bag, in file order."""
    from rosbags.highlevel import AnyReader

    from formation_ctrl.bag import stamp_of, typestore
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = stamp_of(msg) if hasattr(msg, "header") or hasattr(msg, "clock") else None
            out.setdefault(conn.topic, []).append((stamp, msg))
    return out


class RosProbe:
    """An rclpy context and node of the test process on a private domain (context manager)."""

    def __init__(self, env: dict[str, str], name: str = "probe") -> None:
        self.env, self.name = env, name

    def __enter__(self) -> "RosProbe":
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self._old = os.environ["ROS_DOMAIN_ID"]
        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def spin_until(self, condition, timeout: float = 10.0) -> bool:
        """Spin until ``condition()`` holds (event-driven, bounded)."""
        import time
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def __exit__(self, *exc) -> None:
        import rclpy
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        os.environ["ROS_DOMAIN_ID"] = self._old


def start_follower(name: str, params: dict, env: dict[str, str]) -> subprocess.Popen:
    """A follower process with the given ROS parameters (YAML file in a temp dir)."""
    import tempfile

    from formation_ctrl.nodes.ros_common import params_file_text
    path = Path(tempfile.mkdtemp()) / f"{name}.yaml"
    path.write_text(params_file_text(f"/{name}/follower", params))
    return subprocess.Popen([str(BIN / "follower"), "--ros-args", "-r", f"__ns:=/{name}", "-r",
                             "__node:=follower", "--params-file", str(path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
