"""ROS endpoints of a test process (rclpy is imported only here, and only when used).

* :class:`RosProbe` – an rclpy context, node and executor of the test on a private domain;
* :func:`start_follower` – one ``follower`` process with a parameter file;
* :class:`FollowerHarness` – a follower process and a probe playing its world: the test
  publishes scripted reference and own poses (``PoseStamped``, frame ``map``) and waits for the
  follower's commands and statuses of each stamp.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from sim_world.testing.env import BIN, private_env
from sim_world.testing.processes import stop_process


class RosProbe:
    """An rclpy context and node of the test process in ``env``'s domain (context manager).

    While it is open, ``os.environ["ROS_DOMAIN_ID"]`` is the probe's domain.
    """

    def __init__(self, env: dict[str, str], name: str = "probe") -> None:
        self.env, self.name = env, name

    def __enter__(self) -> "RosProbe":
        from formation_ctrl import rosenv
        rosenv.apply_defaults()                 # loopback-only before rclpy loads
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self._old = os.environ.get("ROS_DOMAIN_ID")
        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``condition()`` holds (event-driven, at most ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def __exit__(self, *exc) -> None:
        import rclpy
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        if self._old is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = self._old


def start_follower(name: str, params: Mapping[str, Any], env: dict[str, str],
                   params_dir: str | os.PathLike | None = None,
                   stderr: Any = subprocess.PIPE) -> subprocess.Popen:
    """A ``follower`` process ``/<name>/follower`` with ``params`` (a ``--params-file`` written
    to ``params_dir``, default a new temporary directory); its stderr goes to ``stderr``
    (default a pipe: read it, or pass a file, if the follower logs much)."""
    from sim_world.cli.launch_specs import params_file_text
    folder = Path(params_dir) if params_dir is not None else Path(tempfile.mkdtemp())
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(params_file_text(f"/{name}/follower", dict(params)))
    return subprocess.Popen([str(BIN / "follower"), "--ros-args", "-r", f"__ns:=/{name}", "-r",
                             "__node:=follower", "--params-file", str(path)], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=stderr, text=True)


def _pose7(pose: Any) -> np.ndarray:
    """A (7,) pose [x, y, z, qx, qy, qz, qw] from itself or from planar [x, y, yaw] (m, rad)."""
    from formation_ctrl.pose import from_planar
    pose = np.asarray(pose, dtype=float)
    return from_planar(pose) if pose.shape == (3,) else pose


class FollowerHarness:
    """One follower process against scripted poses (see the module text); close() ends it.

    Args:
        params: the follower's ROS parameters (its scheme, ``references``, controller
            parameters, ``sync``, ...; as in the parameter files formation-run writes).
        name: vehicle name (namespace ``/<name>``).
        workdir: where the parameter file and the ROS logs go (default: a temporary directory).
        dt: step length for :meth:`step` stamps (s).
        env: the process's environment (default :func:`private_env`).
        ready_timeout: how long to wait for the follower's endpoints (s).
    """

    def __init__(self, params: Mapping[str, Any], name: str = "f1",
                 workdir: str | os.PathLike | None = None, dt: float = 0.01,
                 env: dict[str, str] | None = None, ready_timeout: float = 30.0) -> None:
        self.name, self.params, self.dt_ns = name, dict(params), int(round(dt * 1e9))
        self.workdir = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp())
        self.env = env or private_env(ROS_LOG_DIR=str(self.workdir / "ros_log"))
        self.references = list(self.params.get("references", ["leader"]))
        self.commands: dict[int, Any] = {}    # stamp (ns) -> command message
        self.statuses: dict[int, Any] = {}    # stamp (ns) -> FollowerStatus
        self.returncode: int | None = None
        self.probe: RosProbe | None = None
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.workdir / f"{name}.log"
        with open(self.log_path, "w") as log:
            self.proc = start_follower(name, self.params, self.env, self.workdir, stderr=log)
        try:
            self.probe = RosProbe(self.env, name=f"{name}_harness").__enter__()
            self._connect(ready_timeout)
        except BaseException:
            self.close()
            raise

    @property
    def log(self) -> str:
        """The follower's log (its stderr) so far."""
        return self.log_path.read_text(errors="replace")

    def _connect(self, timeout: float) -> None:
        from geometry_msgs.msg import PoseStamped

        from formation_ctrl import ros as rc
        from formation_ctrl.commands import command_kind
        from msg_defs.msg import FollowerStatus
        node = self.probe.node
        self.kind = command_kind(self.params.get("command_kind", "twist"))
        self.reference_pubs = {r: node.create_publisher(PoseStamped, rc.pose_topic(r),
                                                        rc.DATA_QOS) for r in self.references}
        self.pose_pub = node.create_publisher(PoseStamped, rc.pose_topic(self.name), rc.DATA_QOS)
        node.create_subscription(rc.message_class(self.kind.type_name), self.kind.topic(self.name),
                                 lambda m: self.commands.__setitem__(rc.stamp_ns(m.header.stamp), m),
                                 rc.CONTROL_QOS)
        node.create_subscription(FollowerStatus, rc.status_topic(self.name),
                                 lambda m: self.statuses.__setitem__(rc.stamp_ns(m.header.stamp), m),
                                 rc.CONTROL_QOS)
        pubs = [self.pose_pub, *self.reference_pubs.values()]
        ready = self.spin_until(lambda: self.proc.poll() is not None or (
            all(p.get_subscription_count() >= 1 for p in pubs)
            and node.count_publishers(rc.status_topic(self.name)) >= 1), timeout)
        if self.proc.poll() is not None:
            raise RuntimeError(f"follower {self.name} exited with {self.proc.returncode}:\n"
                               f"{self.log}")
        if not ready:
            raise TimeoutError(f"follower {self.name}: endpoints not matched within {timeout} s")

    # --- publishing ---------------------------------------------------------------------------
    def message(self, pose: Any, stamp_ns: int, frame: str = "map"):
        """A ``PoseStamped`` of ``pose`` ((7,) or planar (3,)) with stamp ``stamp_ns``."""
        from geometry_msgs.msg import PoseStamped

        from formation_ctrl import ros as rc
        msg = PoseStamped()
        msg.header.stamp = rc.step_stamp(int(stamp_ns), 1)
        msg.header.frame_id = frame
        rc.fill_pose(msg.pose, _pose7(pose))
        return msg

    def publish_reference(self, pose: Any, stamp_ns: int, reference: str | None = None,
                          frame: str = "map") -> None:
        """Publish a reference's pose (default: the first of ``references``, the leader)."""
        self.reference_pubs[reference or self.references[0]].publish(
            self.message(pose, stamp_ns, frame))

    def publish_pose(self, pose: Any, stamp_ns: int, frame: str = "map") -> None:
        """Publish the follower's own pose (it answers each with a command of that stamp)."""
        self.pose_pub.publish(self.message(pose, stamp_ns, frame))

    # --- waiting ------------------------------------------------------------------------------
    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin the test's node until ``condition()`` holds (at most ``timeout`` s)."""
        return self.probe.spin_until(condition, timeout)

    def wait_for(self, stamp_ns: int, timeout: float = 10.0) -> tuple[np.ndarray, Any]:
        """The command (as its (6,) array, see formation_ctrl.commands) and the status the
        follower published for own-pose stamp ``stamp_ns``; TimeoutError if they do not come."""
        if not self.spin_until(lambda: stamp_ns in self.commands and stamp_ns in self.statuses,
                               timeout):
            raise TimeoutError(f"follower {self.name}: no command and status for stamp "
                               f"{stamp_ns} ns within {timeout} s (exit code "
                               f"{self.proc.poll()})")
        return self.kind.read(self.commands[stamp_ns]), self.statuses[stamp_ns]

    def step(self, k: int, own: Any, references: Any = None, timeout: float = 10.0
             ) -> tuple[np.ndarray, Any]:
        """Step ``k`` (stamp k * dt): publish the references' poses (one pose for the first
        reference, or a mapping name -> pose; None: none) and then the own pose, and wait for
        the answer (:meth:`wait_for`)."""
        stamp = k * self.dt_ns
        if references is not None:
            refs = references if isinstance(references, Mapping) else {None: references}
            for ref, pose in refs.items():
                self.publish_reference(pose, stamp, ref)
        self.publish_pose(own, stamp)
        return self.wait_for(stamp, timeout)

    # --- end ----------------------------------------------------------------------------------
    def close(self, timeout: float = 10.0) -> int:
        """Stop the follower (SIGINT; SIGKILL and ``fastdds shm clean`` after ``timeout`` s) and
        the test's node; returns the follower's exit code (also in ``returncode``)."""
        if self.returncode is None:
            self.returncode = stop_process(self.proc, timeout, env=self.env)
        if self.probe is not None:
            self.probe.__exit__(None, None, None)
            self.probe = None
        return self.returncode

    def __enter__(self) -> "FollowerHarness":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
