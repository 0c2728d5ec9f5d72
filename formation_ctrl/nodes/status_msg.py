"""Serialize a ``msg_defs/FollowerStatus`` of a controller's ``status()`` dict (raw publish)."""

from __future__ import annotations

from typing import Any

from formation_ctrl.bag import status_fields
from formation_ctrl.bag.codec import encode_status
from formation_ctrl.ros.node import MAP_FRAME


def status_cdr(status: dict[str, Any], vehicle: str, stamp_ns: int) -> bytes:
    """The CDR of the FollowerStatus of ``vehicle`` at ``stamp_ns`` (ns; frame ``map``) for
    ``publisher.publish(bytes)``: fields missing from ``status`` keep their defaults, unknown
    ones raise BagError (:func:`formation_ctrl.bag.status_fields`)."""
    return encode_status(status_fields({**status, "vehicle": vehicle}), stamp_ns, MAP_FRAME)
