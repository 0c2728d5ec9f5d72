"""Helpers for the integration tests that start real node processes over DDS (loopback only)."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
_domains = itertools.count(1)


def private_env(**extra: str) -> dict[str, str]:
    """Environment for a child run: loopback discovery and a domain of its own (1..99, unique)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(100 + (os.getpid() + next(_domains)) % 100)
    env.update(extra)
    return env


def formation_run(*args: str, env: dict[str, str] | None = None, timeout: float = 120.0
                  ) -> subprocess.CompletedProcess:
    """Run ``formation-run`` with the given arguments; returns the completed process."""
    return subprocess.run([str(BIN / "formation-run"), "--quiet", *args], env=env or private_env(),
                          capture_output=True, text=True, timeout=timeout)


def read_bag(bag: Path) -> dict[str, list]:
    """topic -> list of (stamp_ns, deserialized message) of a bag, in file order."""
    from rosbags.highlevel import AnyReader

    from formation_ctrl.bagio import stamp_of, typestore
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = stamp_of(msg) if hasattr(msg, "header") or hasattr(msg, "clock") else None
            out.setdefault(conn.topic, []).append((stamp, msg))
    return out
