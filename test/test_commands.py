"""Command packing of :mod:`formation_ctrl.commands`: the one map between a DriveCommand and
the ``(6,)`` command layout."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from formation_ctrl.commands import DRIVE_FIELDS, command_kind, drive_command, drive_fields

ROOT = Path(__file__).resolve().parent.parent


def test_drive_fields_follow_the_message_definition() -> None:
    lines = (ROOT / "msg_defs" / "msg" / "DriveCommand.msg").read_text().splitlines()
    fields = [ln.split()[1] for ln in lines if ln.startswith("float64 ")]
    assert tuple(fields) == DRIVE_FIELDS


def test_drive_packing_round_trip_batched_and_through_a_message() -> None:
    cmd = np.zeros((4, 6))
    cmd[:, 0], cmd[:, 1] = [1.5, -8.0, 0.0, 5.0], [0.1, -0.5, 0.0, 0.25]
    fields = drive_fields(cmd)
    assert fields.shape == (4, 5)
    assert np.array_equal(fields[:, DRIVE_FIELDS.index("acceleration")], cmd[:, 0])
    assert np.array_equal(fields[:, DRIVE_FIELDS.index("steering_angle")], cmd[:, 1])
    assert np.array_equal(drive_command(fields), cmd)
    kind = command_kind("drive")
    msg = kind.fill(SimpleNamespace(**{name: 7.0 for name in DRIVE_FIELDS}), cmd[1])
    assert (msg.acceleration, msg.steering_angle, msg.speed) == (-8.0, -0.5, 0.0)
    assert np.array_equal(kind.read(msg), cmd[1])
