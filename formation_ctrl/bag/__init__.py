"""Formation bags: reading, writing and converting the messages of a recorded run.

ROS-free (rosbags, the ``mcap`` library and numpy). Use it as ``from formation_ctrl import bag``
then ``bag.read_bag(...)``: the names below are the modules' (loaded on first use, so that the
message layer below, which the command vocabulary and the codec build on, imports without the
reader and writer above it); the modules, one concern each:

* :mod:`~formation_ctrl.bag.types` — message type names and the typestore with the ``msg_defs``
  messages (their field lists: :mod:`formation_ctrl.interfaces`);
* :mod:`~formation_ctrl.bag.messages` — arrays and dicts <-> messages (``make_*``, ``fill_*``,
  ``*_from_msg``);
* :mod:`~formation_ctrl.bag.codec` — fixed-layout CDR encoders and the bulk numpy decoder;
* :mod:`~formation_ctrl.bag.layout` — the topics a run records and the run_info / summary YAML
  (topic names: :mod:`formation_ctrl.topics`, stamps: :mod:`formation_ctrl.stamps`);
* :mod:`~formation_ctrl.bag.writer` — the crash-safe recorder and offline-result bags;
* :mod:`~formation_ctrl.bag.reader` — the one reader (MCAP through the ``mcap`` library, SQLite3
  through rosbags), tolerant of truncation and damage.
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> the module of this package that defines it
_EXPORTS = {
    "decode_stamped": "codec", "encode_clock": "codec", "encode_command": "codec",
    "encode_header_doubles": "codec", "encode_odometry": "codec", "encode_pose_stamped": "codec",
    "encode_string": "codec", "encode_twist_stamped": "codec",
    "dump_yaml": "layout", "layout_topics": "layout", "run_info_dict": "layout",
    "fill_header": "messages", "fill_pose": "messages", "fill_spec": "messages",
    "fill_status": "messages", "fill_twist": "messages", "make_pose_stamped": "messages",
    "make_spec": "messages", "make_status": "messages", "make_string": "messages",
    "make_twist_stamped": "messages", "pose_from_msg": "messages", "spec_fields": "messages",
    "spec_from_msg": "messages", "status_fields": "messages", "status_from_msg": "messages",
    "twist_from_msg": "messages",
    "BagData": "reader", "BagReadError": "reader", "TopicInfo": "reader", "read_bag": "reader",
    "CLOCK_TYPE": "types", "DRIVE_TYPE": "types", "MARKERS_TYPE": "types",
    "NEIGHBORS_TYPE": "types", "ODOM_TYPE": "types", "POSE_TYPE": "types", "SPEC_FIELDS": "types",
    "SPEC_KINDS": "types", "SPEC_TYPE": "types", "STATUS_ARRAYS": "types", "STATUS_BOOLS": "types",
    "STATUS_FIELDS": "types", "STATUS_FLOATS": "types", "STATUS_INTS": "types",
    "STATUS_SPECS": "types", "STATUS_STRINGS": "types", "STATUS_TYPE": "types",
    "STRING_TYPE": "types", "TWIST_TYPE": "types", "WRENCH_TYPE": "types", "BagError": "types",
    "message_fields": "types", "msg_class": "types", "msg_dir": "types", "typestore": "types",
    "BagRecorder": "writer", "BagWriteError": "writer", "WRITE_FAILED": "writer",
    "write_offline_bag": "writer",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """A name of :data:`_EXPORTS`, imported from its module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
