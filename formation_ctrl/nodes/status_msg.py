"""Build a ``msg_defs/FollowerStatus`` message from a controller's ``status()`` dict."""

from __future__ import annotations

from typing import Any

from msg_defs.msg import FollowerStatus

from formation_ctrl.bag import fill_status
from formation_ctrl.nodes.ros_common import MAP_FRAME


def status_message(status: dict[str, Any], vehicle: str, stamp: Any) -> FollowerStatus:
    """A FollowerStatus for ``vehicle`` at ``stamp`` (fields missing from ``status`` keep defaults)."""
    msg = FollowerStatus()
    fill_status(msg, {**status, "vehicle": vehicle})
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = MAP_FRAME
    return msg
