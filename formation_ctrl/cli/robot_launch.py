"""One follower on a real robot, as plain data: what ``launch/follower.launch.py`` starts
(ROS-free; ``launch`` and ``launch_ros`` are imported only by the launch file).

:func:`follower_launch` turns the launch arguments (:data:`LAUNCH_ARGUMENTS`, all strings) into
a :class:`FollowerLaunch`: the follower node's namespace, its parameters and its topic
remappings. What comes from where:

* the vehicle class (``vehicle_class``: a shipped name or a class YAML file, see
  docs/vehicle_classes.md): the scheme's follower limits and the slot's details
  (:attr:`formation_ctrl.schemes.contract.Scheme.robot_params`), the default slot
  (``spacing`` straight behind the leader), and the runtime's parameters of the class
  (:func:`formation_ctrl.runtime.limits.class_runtime_params`, as in a simulated formation of
  the class: the command limits and safe stop, the health bounds of the slot, the stale timeout
  and the dead-reckoning limit);
* ``slot`` ``[x, y]`` (m, x forward, y left of the leader; ``slot_kind`` rigid or path);
* the wiring: the leader's pose topic and type (remapped onto the reference ``leader``), the
  own pose topic and type, the command topic and type, the frame both poses are in; real time
  (``sync: latest``, the node's clock), no world to synchronise with (``delay_compensation``
  off, no ready announcement), best-effort inputs (they hear sensor-data and default QoS alike);
* ``params_file``: a follower parameter file applied last (gains, any parameter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from formation_ctrl import rosenv

rosenv.apply_defaults()      # before rclpy loads (formation_ctrl.ros): loopback DDS unless set

from formation_ctrl.params import ParameterError
from formation_ctrl.ros.adapters import CMD_TYPES, POSE_TYPES, TF_TOPIC
from formation_ctrl.runtime.limits import class_runtime_params
from formation_ctrl.schemes import SchemeError, get_scheme
from formation_ctrl.vehicle_class import load_vehicle_class

PACKAGE = "formation_ctrl"
LEADER = "leader"                     # the reference's name (its topic is remapped)
# Arguments of launch/follower.launch.py: name -> (default, description); all strings.
LAUNCH_ARGUMENTS: dict[str, tuple[str, str]] = {
    "vehicle": ("f1", "this robot's name: the node is /<vehicle>/follower, its relative topics "
                "(pose, cmd_vel, status) are in /<vehicle>"),
    "vehicle_class": ("diff_drive", "vehicle class: diff_drive, car, boat or a class YAML file "
                      "(limits, safe stop, default spacing)"),
    "scheme": ("consensus", "formation scheme of this follower (consensus or "
               "nn_leader_follower place the slot; others need params_file)"),
    "slot": ("", "slot [x, y] (m): x forward of the leader (< 0 behind), y to its left; '' = "
             "the class's spacing straight behind"),
    "slot_kind": ("rigid", "rigid (fixed in the leader's body frame) or path (on the leader's "
                  "travelled path, as a convoy; consensus)"),
    "leader_topic": ("/leader/pose", "the leader's pose topic"),
    "leader_type": ("PoseStamped", "its message type: " + ", ".join(POSE_TYPES)),
    "pose_topic": ("", "this robot's own pose topic ('' = pose, odom or /tf by type, in its "
                   "namespace)"),
    "pose_type": ("PoseStamped", "its message type: " + ", ".join(POSE_TYPES)),
    "frame": ("map", "the frame both poses are in (map, odom, ...)"),
    "base_frame": ("base_link", "tf: this robot's child frame (the transform frame -> it)"),
    "leader_frame": ("leader/base_link", "tf: the leader's child frame"),
    "cmd_topic": ("cmd_vel", "the velocity command topic"),
    "cmd_type": ("TwistStamped", "its message type: " + ", ".join(CMD_TYPES)),
    "qos": ("best_effort", "reliability of the pose subscriptions: best_effort (hears every "
            "publisher) or reliable"),
    "use_sim_time": ("false", "take the time from /clock (true/false)"),
    "params_file": ("", "a follower parameter YAML applied last ('' = none)"),
}


@dataclass(frozen=True)
class FollowerLaunch:
    """The follower node of one robot."""

    namespace: str                                # "/<vehicle>"
    parameters: dict[str, Any]
    remappings: list[tuple[str, str]] = field(default_factory=list)
    params_file: str = ""                         # applied after ``parameters`` ('' = none)

    @property
    def fqn(self) -> str:
        return f"{self.namespace}/follower"


def _flag(value: str, name: str) -> bool:
    if value.lower() not in ("true", "false", "1", "0"):
        raise ParameterError(f"launch argument {name}: {value!r} is not true or false")
    return value.lower() in ("true", "1")


def _choice(value: str, name: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ParameterError(f"launch argument {name}: {value!r} is not one of "
                             f"{', '.join(allowed)}")
    return value


def parse_slot(text: str, default: tuple[float, float]) -> tuple[float, float]:
    """``"[x, y]"`` (or ``"x, y"``; m) -> (x, y); '' -> ``default``.

    Raises:
        ParameterError: not two finite numbers.
    """
    if not text.strip():
        return default
    try:
        value = yaml.safe_load(text if text.strip().startswith("[") else f"[{text}]")
        x, y = (float(v) for v in value)
    except (yaml.YAMLError, TypeError, ValueError):
        raise ParameterError(f"launch argument slot: {text!r} is not [x, y] in metres, e.g. "
                             "[-1.0, 0.5]") from None
    if not (math.isfinite(x) and math.isfinite(y)) or math.hypot(x, y) < 1e-3:
        raise ParameterError(f"launch argument slot: {text!r}: two finite numbers, not both 0")
    return x, y


def _default_topic(kind: str, vehicle: str | None) -> str:
    """The follower's topic for a pose input of ``kind`` (adapters' naming)."""
    if kind == "tf":
        return TF_TOPIC
    suffix = "odom" if kind == "Odometry" else "pose"
    return suffix if vehicle is None else f"/{vehicle}/{suffix}"


def follower_launch(values: dict[str, str]) -> FollowerLaunch:
    """The follower of the launch arguments ``values`` (missing ones at their defaults).

    Raises:
        ParameterError: a bad argument (the message names it); VehicleClassError: an unusable
            class file.
    """
    v = {name: str(values.get(name, default)) for name, (default, _) in LAUNCH_ARGUMENTS.items()}
    vehicle = v["vehicle"].strip().strip("/")
    if not vehicle.replace("_", "a").isalnum() or not vehicle[:1].isalpha() or vehicle == LEADER:
        raise ParameterError(f"launch argument vehicle: {v['vehicle']!r} is not a ROS name "
                             f"(a letter, then letters, digits, '_'; not {LEADER!r})")
    cls = load_vehicle_class(v["vehicle_class"])
    try:
        scheme = get_scheme(v["scheme"])
    except SchemeError as err:
        raise ParameterError(f"launch argument scheme: {err}") from None
    for name, allowed in (("leader_type", POSE_TYPES), ("pose_type", POSE_TYPES),
                          ("cmd_type", CMD_TYPES), ("qos", ("best_effort", "reliable")),
                          ("slot_kind", ("rigid", "path"))):
        _choice(v[name], name, allowed)
    if "tf" in (v["leader_type"], v["pose_type"]) and v["leader_type"] != v["pose_type"]:
        raise ParameterError("launch arguments leader_type / pose_type: tf for both or neither "
                             "(the follower reads one transform tree)")
    offset = parse_slot(v["slot"], (-cls.spacing, 0.0))
    params = scheme.robot_params(vehicle, cls, offset, v["slot_kind"])
    references = [LEADER, vehicle] if vehicle in str(params.get("graph.references", "")) \
        else [LEADER]
    params.update(
        scheme=scheme.name, references=references, command_kind="twist",
        pose_type=v["pose_type"], reference_pose_type=v["leader_type"], cmd_type=v["cmd_type"],
        pose_frame_pair=[v["frame"], v["base_frame"]], frame_id=v["frame"],
        reference_child_frames=[v["leader_frame"]] + [v["base_frame"]] * (len(references) - 1),
        sync="latest", t_start=0.0, delay_compensation=False, announce_ready=False,
        qos_reliability=v["qos"], use_sim_time=_flag(v["use_sim_time"], "use_sim_time"),
        **class_runtime_params(cls, [offset]))
    remaps = []
    if v["leader_type"] != "tf":
        remaps.append((_default_topic(v["leader_type"], LEADER), v["leader_topic"]))
        if v["pose_topic"]:
            remaps.append((_default_topic(v["pose_type"], None), v["pose_topic"]))
    remaps.append(("cmd_vel", v["cmd_topic"]))
    params_file = v["params_file"].strip()
    if params_file and not Path(params_file).is_file():
        raise ParameterError(f"launch argument params_file: {params_file} is not a file")
    return FollowerLaunch(f"/{vehicle}", params, [(a, b) for a, b in remaps if a != b],
                          params_file)
