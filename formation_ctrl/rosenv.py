"""Safe ROS 2 environment defaults, applied before rclpy is imported (network rule).

Every entry point of the project calls :func:`apply_defaults` first. DDS must never send a packet
to any address but loopback (../shared/STACK.md §2): discovery is confined to localhost, the
domain defaults to a fixed project domain, and logs go to a project directory instead of ~/.ros.
Fast DDS gets the project's profile file (a faster reliable-protocol heartbeat, nothing else).
Values the user set explicitly are kept.

Run isolation: a formation run owns its ROS domain for as long as it runs (:func:`claim_domain`,
an exclusive ``fcntl.flock`` on ``/tmp/formation_ctrl_domains/<id>.lock``; the kernel releases
it when the process exits or crashes, so a lock left by a dead process never blocks). Ids are
drawn from the range the ROS 2 "ROS_DOMAIN_ID" concept page calls safe on Linux, 0-101 (higher
ids collide with the ephemeral port range), minus 0 (the default domain of every other ROS 2
program); ``FORMATION_CTRL_DOMAINS=A-B`` narrows the pool.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from pathlib import Path

DEFAULT_DOMAIN_ID = "42"
# Reliable-protocol timing (heartbeat period) for Fast DDS; see the file's comment.
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "formation_ctrl_domains"
SAFE_DOMAINS = range(1, 102)   # ROS 2 on Linux: 0-101 safe; 0 left to other ROS 2 programs
POOL_VARIABLE = "FORMATION_CTRL_DOMAINS"
FASTDDS_PROFILES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "config", "fastdds.xml")


def apply_defaults(domain_id: str | int | None = None) -> dict[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_DOMAIN_ID and ROS_LOG_DIR unless already set.

    Args:
        domain_id: domain to use when ``ROS_DOMAIN_ID`` is unset (default 42).

    Returns:
        The three values now in force.
    """
    if "rclpy" in sys.modules and os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") is None:
        raise RuntimeError("rclpy was imported before the loopback-only DDS defaults were applied")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(domain_id if domain_id is not None
                                               else DEFAULT_DOMAIN_ID))
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(tempfile.gettempdir(),
                                                      "formation_ctrl_ros_log"))
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", FASTDDS_PROFILES)
    return {k: os.environ[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
                                       "ROS_LOG_DIR")}


LEASE_VARIABLE = "FORMATION_CTRL_DOMAIN_LEASE"   # "<id>:<pid of the holder>", see lease()


class DomainBusy(RuntimeError):
    """The requested ROS domain is held by a running formation run (or none is free)."""


class DomainLock:
    """An exclusive hold on one ROS domain id for this process (released by :meth:`release`,
    on exit, or by the kernel when the process dies)."""

    def __init__(self, domain_id: int, fd: int | None) -> None:
        self.domain_id = domain_id
        self._fd: int | None = fd

    def release(self) -> None:
        """Give the domain back (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)    # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> "DomainLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def domain_pool() -> range:
    """The ids :func:`claim_domain` may pick: ``FORMATION_CTRL_DOMAINS=A-B`` or 1-101."""
    text = os.environ.get(POOL_VARIABLE, "").strip()
    if not text:
        return SAFE_DOMAINS
    try:
        low, _, high = text.partition("-")
        pool = range(int(low), int(high or low) + 1)
    except ValueError:
        raise DomainBusy(f"{POOL_VARIABLE}={text!r}: expected A-B (domain ids)") from None
    if not pool or pool.start < 0 or pool.stop > 233:
        raise DomainBusy(f"{POOL_VARIABLE}={text!r}: ids must lie in 0-232")
    return pool


def try_lock(domain_id: int, owner: str = "") -> DomainLock | None:
    """Lock ``domain_id`` without waiting; None if another process holds it. ``owner`` (the
    run's name) and the pid are written into the lock file for the refusal message."""
    path = DOMAIN_LOCK_DIR / f"{domain_id}.lock"
    try:
        if not DOMAIN_LOCK_DIR.is_dir():   # shared by every user of the host, like /tmp
            DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
            os.chmod(DOMAIN_LOCK_DIR, 0o1777)
        try:
            fd, writable = os.open(path, os.O_RDWR | os.O_CREAT, 0o666), True
        except PermissionError:    # another user's lock file: flock works read-only too
            fd, writable = os.open(path, os.O_RDONLY), False
    except OSError as err:
        raise DomainBusy(f"cannot open the domain lock {path}: {err.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    if writable:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {owner}\n".encode())
    return DomainLock(domain_id, fd)


def lease(lock: DomainLock) -> dict[str, str]:
    """Environment that lends a held domain to a child (e.g. a test harness starting
    ``formation-run``): the child's :func:`claim_domain` accepts the fixed id although this
    process holds its lock."""
    return {"ROS_DOMAIN_ID": str(lock.domain_id),
            LEASE_VARIABLE: f"{lock.domain_id}:{os.getpid()}"}


def leased(domain_id: int) -> bool:
    """True if this process's environment holds a lease of ``domain_id`` from the process that
    holds its lock."""
    holder = lock_holder(domain_id).partition(" ")[0]
    return bool(holder) and os.environ.get(LEASE_VARIABLE) == f"{domain_id}:{holder}"


def lock_holder(domain_id: int) -> str:
    """'pid NAME' written by the process holding ``domain_id`` (best effort, may be '')."""
    try:
        return (DOMAIN_LOCK_DIR / f"{domain_id}.lock").read_text().strip()
    except OSError:
        return ""


def claim_domain(fixed: str | int | None = None, owner: str = "",
                 pool: range | None = None) -> DomainLock:
    """Hold a ROS domain no other formation run on this host holds (the caller exports it as
    ``ROS_DOMAIN_ID`` for its nodes).

    Args:
        fixed: the user's ``ROS_DOMAIN_ID`` (kept if free); None or '' = pick a free id of
            :func:`domain_pool`, starting at an offset from the pid so concurrent runs spread.
        owner: name of the run (shown to a run refused for the same id).
        pool: ids to pick from (default :func:`domain_pool`).

    Raises:
        DomainBusy: ``fixed`` is held by a running formation run, is not an id, or every id of
            the pool is taken.
    """
    if fixed not in (None, ""):
        try:
            domain_id = int(str(fixed))
        except ValueError:
            raise DomainBusy(f"ROS_DOMAIN_ID={fixed!r} is not a number") from None
        lock = try_lock(domain_id, owner)
        if lock is None and leased(domain_id):
            return DomainLock(domain_id, None)      # the holder (a test harness) lent it to us
        if lock is None:
            pid, _, run = lock_holder(domain_id).partition(" ")
            who = f" (pid {pid}, {run or '?'})" if pid else ""
            raise DomainBusy(f"ROS_DOMAIN_ID={domain_id} is in use by a running formation run{who};"
                             " two runs in one domain mix into each other's bags: unset "
                             "ROS_DOMAIN_ID (a free id is picked) or choose another")
    else:
        pool = domain_pool() if pool is None else pool
        start = os.getpid() % len(pool)
        for i in range(len(pool)):
            domain_id = pool[(start + i) % len(pool)]
            if (lock := try_lock(domain_id, owner)) is not None:
                break
        else:
            raise DomainBusy(f"every ROS domain id {pool.start}-{pool.stop - 1} is held by a "
                             "running formation run")
    return lock


def clean_shared_memory(env: dict[str, str] | None = None) -> None:
    """Remove Fast DDS shared-memory segments left by killed processes (``fastdds shm clean``
    of this environment)."""
    import subprocess
    from pathlib import Path
    tool = Path(sys.executable).parent / "fastdds"
    if tool.exists():
        subprocess.run([str(tool), "shm", "clean"], env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=30, check=False)
