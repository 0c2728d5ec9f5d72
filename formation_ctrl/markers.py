"""Visualization of a formation as marker descriptions (ROS-free).

:func:`formation_markers` turns poses, desired slots and links into plain dicts with the fields of
``visualization_msgs/Marker`` (the markers node converts them), so RViz or Foxglove can show a live
run or a replayed bag:

* ``vehicles``: an arrow per vehicle at its pose (leader/references black, followers coloured);
* ``slots``: a small sphere at each follower's desired slot (from its commanded specification);
* ``links``: a line list reference -> follower, and follower -> its slot;
* ``safety``: a flat cylinder of the safety distance around each follower (when given).
"""

from __future__ import annotations

from typing import Any

import numpy as np

FOLLOWER_COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
                    (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5)]
BLACK = (0.1, 0.1, 0.1)


def _marker(ns: str, mid: int, kind: str, **fields: Any) -> dict[str, Any]:
    out = {"ns": ns, "id": mid, "type": kind, "pose": [0, 0, 0, 0, 0, 0, 1.0],
           "scale": (1.0, 1.0, 1.0), "color": (*BLACK, 1.0), "points": []}
    out.update(fields)
    return out


def formation_markers(references: dict[str, np.ndarray], followers: dict[str, np.ndarray],
                      slots: dict[str, np.ndarray], safety_distance: float = 0.0
                      ) -> list[dict[str, Any]]:
    """Marker dicts of one formation snapshot.

    Args:
        references: name -> pose ``(7,)`` (leader, or vl1/vl2), map frame.
        followers: name -> pose ``(7,)``, map frame.
        slots: follower name -> desired position ``(3,)`` (m, map); missing = not shown.
        safety_distance: radius (m) of the safety circle around each follower (0 = none).
    """
    markers: list[dict[str, Any]] = []
    for i, (name, pose) in enumerate(references.items()):
        markers.append(_marker("references", i, "ARROW", pose=list(pose), scale=(3.0, 0.6, 0.6),
                               color=(*BLACK, 1.0), text=name))
    first_ref = next(iter(references.values()), None)
    links = []
    for i, (name, pose) in enumerate(followers.items()):
        colour = FOLLOWER_COLOURS[i % len(FOLLOWER_COLOURS)]
        markers.append(_marker("vehicles", i, "ARROW", pose=list(pose), scale=(2.5, 0.5, 0.5),
                               color=(*colour, 1.0), text=name))
        slot = slots.get(name)
        if slot is not None and np.all(np.isfinite(slot)):
            markers.append(_marker("slots", i, "SPHERE",
                                   pose=[*map(float, slot), 0.0, 0.0, 0.0, 1.0],
                                   scale=(0.8, 0.8, 0.8), color=(*colour, 0.5)))
            links += [pose[:3], slot]
        if first_ref is not None:
            links += [first_ref[:3], pose[:3]]
        if safety_distance > 0.0:
            markers.append(_marker("safety", i, "CYLINDER",
                                   pose=[*map(float, pose[:3]), 0.0, 0.0, 0.0, 1.0],
                                   scale=(2 * safety_distance, 2 * safety_distance, 0.05),
                                   color=(*colour, 0.15)))
    markers.append(_marker("links", 0, "LINE_LIST", scale=(0.08, 0.0, 0.0),
                           color=(0.4, 0.4, 0.4, 0.8),
                           points=[tuple(map(float, p)) for p in links]))
    return markers
