"""Visualization markers: the builder (ROS-free) and the recorded /formation/markers topic."""

from __future__ import annotations

import numpy as np

from formation_ctrl.markers import formation_markers
from formation_ctrl.pose import from_planar


def test_markers_show_vehicles_slots_links_and_safety_radius():
    refs = {"leader": from_planar([0.0, 0.0, 0.0])}
    followers = {"f1": from_planar([-10.0, 0.0, 0.0]), "f2": from_planar([-15.0, 5.0, 0.0])}
    slots = {"f1": np.array([-10.0, 0.0, 0.0]), "f2": np.array([np.nan, 0.0, 0.0])}
    markers = formation_markers(refs, followers, slots, safety_distance=2.0)
    by_ns = {}
    for m in markers:
        by_ns.setdefault(m["ns"], []).append(m)
    assert len(by_ns["references"]) == 1 and len(by_ns["vehicles"]) == 2
    assert len(by_ns["slots"]) == 1                      # the non-finite slot is not drawn
    assert by_ns["safety"][0]["scale"][0] == 4.0          # diameter = 2 x safety distance
    links = by_ns["links"][0]["points"]
    assert len(links) == 2 * 3                            # 2 leader links + 1 slot link


def test_a_run_records_markers(lockstep_bag_for_markers):
    from dds_util import read_bag
    topics = read_bag(lockstep_bag_for_markers)
    arrays = [m for _, m in topics["/formation/markers"]]
    assert arrays
    namespaces = {m.ns for m in arrays[-1].markers}
    assert {"references", "vehicles", "slots", "links"} <= namespaces
    assert all(m.header.frame_id == "map" for m in arrays[-1].markers)
