"""Formation bags: reading, writing and converting the messages of a recorded run.

ROS-free (rosbags, the ``mcap`` library and numpy). Use it as ``from formation_ctrl import bag``
then ``bag.read_bag(...)``; the modules, one concern each:

* :mod:`~formation_ctrl.bag.types` — message type and topic names, the typestore with the
  ``msg_defs`` messages, and the FollowerStatus / FormationSpec field lists parsed from their
  ``.msg`` definition;
* :mod:`~formation_ctrl.bag.messages` — arrays and dicts <-> messages (``make_*``, ``fill_*``,
  ``*_from_msg``);
* :mod:`~formation_ctrl.bag.codec` — fixed-layout CDR encoders and the bulk numpy decoder;
* :mod:`~formation_ctrl.bag.layout` — the topics a run records, the stamp convention, the
  run_info / summary YAML;
* :mod:`~formation_ctrl.bag.writer` — the crash-safe recorder and offline-result bags;
* :mod:`~formation_ctrl.bag.reader` — the one reader (MCAP through the ``mcap`` library, SQLite3
  through rosbags), tolerant of truncation and damage.
"""

from __future__ import annotations

from formation_ctrl.bag.codec import (decode_stamped, encode_clock, encode_command,
                                      encode_header_doubles, encode_odometry,
                                      encode_pose_stamped, encode_string, encode_twist_stamped)
from formation_ctrl.bag.layout import dump_yaml, layout_topics, run_info_dict, step_stamp_ns
from formation_ctrl.bag.messages import (fill_header, fill_pose, fill_spec, fill_status,
                                         fill_twist, make_pose_stamped, make_spec, make_status,
                                         make_string, make_twist_stamped, pose_from_msg,
                                         spec_fields, spec_from_msg, split_ns, stamp_of,
                                         status_fields, status_from_msg, twist_from_msg)
from formation_ctrl.bag.reader import BagData, BagReadError, TopicInfo, read_bag
from formation_ctrl.bag.types import (CLOCK_TYPE, COMMAND_TOPICS, DRIVE_TYPE, MARKERS_TOPIC,
                                      MARKERS_TYPE, NEIGHBORS_TYPE, ODOM_TYPE, POSE_TYPE,
                                      RUN_INFO_TOPIC, SPEC_FIELDS, SPEC_KINDS, SPEC_TYPE,
                                      STATUS_ARRAYS, STATUS_BOOLS, STATUS_FIELDS, STATUS_FLOATS,
                                      STATUS_INTS, STATUS_SPECS, STATUS_STRINGS, STATUS_TYPE,
                                      STRING_TYPE, SUMMARY_TOPIC, TWIST_TYPE, WRENCH_TYPE,
                                      BagError, message_fields, msg_class, msg_dir, typestore)
from formation_ctrl.bag.writer import (WRITE_FAILED, BagRecorder, BagWriteError,
                                      write_offline_bag)

__all__ = [
    # types
    "BagError", "CLOCK_TYPE", "COMMAND_TOPICS", "DRIVE_TYPE", "MARKERS_TOPIC", "MARKERS_TYPE",
    "NEIGHBORS_TYPE", "ODOM_TYPE", "POSE_TYPE", "RUN_INFO_TOPIC", "SPEC_FIELDS", "SPEC_KINDS",
    "SPEC_TYPE", "STATUS_ARRAYS", "STATUS_BOOLS", "STATUS_FIELDS", "STATUS_FLOATS",
    "STATUS_INTS", "STATUS_SPECS", "STATUS_STRINGS", "STATUS_TYPE", "STRING_TYPE",
    "SUMMARY_TOPIC", "TWIST_TYPE", "WRENCH_TYPE", "message_fields", "msg_class", "msg_dir",
    "typestore",
    # messages
    "fill_header", "fill_pose", "fill_spec", "fill_status", "fill_twist", "make_pose_stamped",
    "make_spec", "make_status", "make_string", "make_twist_stamped", "pose_from_msg",
    "spec_fields", "spec_from_msg", "split_ns", "stamp_of", "status_fields", "status_from_msg",
    "twist_from_msg",
    # codec
    "decode_stamped", "encode_clock", "encode_command", "encode_header_doubles",
    "encode_odometry", "encode_pose_stamped", "encode_string", "encode_twist_stamped",
    # layout
    "dump_yaml", "layout_topics", "run_info_dict", "step_stamp_ns",
    # writer / reader
    "BagRecorder", "BagWriteError", "WRITE_FAILED", "write_offline_bag", "BagData",
    "BagReadError", "TopicInfo", "read_bag",
]
