"""What a formation bag holds: its topics and the run_info/summary YAML.

Layout (see the project README): ``/clock``, ``/<v>/pose``, ``/<v>/odom``, the follower command
topic (``/<f>/cmd_vel``, ``cmd_drive`` or ``cmd_wrench``), ``/<f>/status``, optionally
``/<f>/neighbors`` and ``/formation/markers``, ``/formation/run_info`` (YAML, once, first) and
``/formation/summary`` (YAML, once, last) (names: :mod:`formation_ctrl.topics`). Header stamps
are ROS time ``k * round(dt * 1e9)`` ns for world step k (:func:`formation_ctrl.stamps.
step_stamp_ns`); scenario time is ``t_start + stamp``. Bag log times are receive times (ns).
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import yaml

from formation_ctrl.bag.types import (
    CLOCK_TYPE,
    MARKERS_TYPE,
    NEIGHBORS_TYPE,
    ODOM_TYPE,
    POSE_TYPE,
    STATUS_TYPE,
    STRING_TYPE,
)
from formation_ctrl.commands import COMMAND_TOPICS
from formation_ctrl.plain import SAFE_LOADER, plain
from formation_ctrl.topics import (
    CLOCK_TOPIC,
    MARKERS_TOPIC,
    RUN_INFO_TOPIC,
    SUMMARY_TOPIC,
    neighbors_topic,
    odom_topic,
    pose_topic,
    status_topic,
)


def layout_topics(world_vehicles: Iterable[str], follower_names: Iterable[str],
                  extra_pose_vehicles: Iterable[str] = (), command_kind: str = "twist",
                  sensing: bool = False, markers: bool = False) -> dict[str, str]:
    """``{topic: msgtype}`` of the project bag layout (see the module docstring).

    The one definition of what a run records: used by formation-run for the recorder and by
    :func:`formation_ctrl.bag.write_offline_bag`.
    """
    topics = {CLOCK_TOPIC: CLOCK_TYPE, RUN_INFO_TOPIC: STRING_TYPE}
    for v in list(world_vehicles):
        topics[pose_topic(v)] = POSE_TYPE
        topics[odom_topic(v)] = ODOM_TYPE
    for v in extra_pose_vehicles:
        topics[pose_topic(v)] = POSE_TYPE
    suffix, cmd_type = COMMAND_TOPICS[command_kind]
    for f in follower_names:
        topics[f"/{f}/{suffix}"] = cmd_type
        topics[status_topic(f)] = STATUS_TYPE
        if sensing:
            topics[neighbors_topic(f)] = NEIGHBORS_TYPE
    if markers:
        topics[MARKERS_TOPIC] = MARKERS_TYPE
    topics[SUMMARY_TOPIC] = STRING_TYPE
    return topics


def run_info_dict(setup: Any, *, mode: str, run_id: str, preset: str | None = None,
                  follower_groups: list[list[str]] | None = None) -> dict[str, Any]:
    """The ``/formation/run_info`` mapping of a run: ``setup`` is its description (the
    simulator's ``Setup``: ``scenario``, ``dt``, ``t_start``, ``n_steps``, the name lists,
    ``controller_params(name)``, ``runtime_params``: the followers' runtime parameters, vehicle
class and health bounds); ``follower_groups``: followers that stepped one batched
    controller (one list per process of several; default none)."""
    return plain({
        "run_id": run_id,
        "scenario": setup.scenario,
        "scheme": setup.scenario.get("scheme"),
        "spec_kind": setup.spec_kind,
        "preset": preset,
        "mode": mode,
        "dt": float(setup.dt),
        "t_start": float(setup.t_start),
        "n_steps": int(setup.n_steps),
        "world_vehicles": list(setup.world_vehicles),
        "follower_names": list(setup.follower_names),
        "reference_names": list(setup.reference_names),
        "followers": {f: dict(setup.controller_params(f)) for f in setup.follower_names},
        "runtime": dict(setup.runtime_params),
        "follower_groups": [list(g) for g in follower_groups or () if len(g) > 1],
    })


def dump_yaml(data: Mapping[str, Any]) -> str:
    """YAML text of a run_info/summary mapping (numpy values converted)."""
    return yaml.safe_dump(plain(dict(data)), sort_keys=False)


def load_yaml(text: str | bytes) -> Any:
    """The value of machine-written YAML text (run_info, summary, a bag's metadata.yaml), as
    ``yaml.safe_load`` gives it.

    Raises:
        yaml.YAMLError: not valid YAML.
    """
    return yaml.load(text, Loader=SAFE_LOADER)
