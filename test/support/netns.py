"""A private test network of Linux network namespaces, with delay and loss on the links.

One namespace per "host" (e.g. the world host and one per follower), each with loopback up and one
interface ``eth0`` (a veth) with an address from the project-private range ``10.213.0.0/24``;
the other veth ends live in a hub namespace that joins them (star topology). Every interface of
the network is created *inside* these namespaces: the default namespace, its interfaces and its
routes are never touched, and no interface of the test network has a path to the real network
(STACK.md §2). IPv6 is disabled in every namespace so the kernel itself sends nothing, and every
host has permanent ARP entries for the others (loss hits data, not address resolution).

Link impairment per host link (both directions, ``delay_ms`` one way, ``loss_pct`` per traversal):

* ``netem`` backend: a kernel bridge in the hub and ``tc qdisc ... netem delay X loss Y`` on both
  ends of the host's veth (needs ``sch_netem``).
* ``userspace`` backend: a small frame switch in the hub namespace (``python -m
  support.netns emulate``, AF_PACKET sockets on the hub-side veths) that delays and drops
  frames exactly like netem without jitter (order kept, independent Bernoulli loss per traversal).
  Used where the kernel has no netem (this machine: ``CONFIG_NET_SCH_NETEM`` not set).

A frame from host i to host j is therefore delayed by ``d_i + d_j`` and lost with probability
``1 - (1 - l_i)(1 - l_j)``; the world host's link is normally unimpaired, so a pose from the
world reaches follower f after ``d_f`` and the command comes back after another ``d_f``.

    with TestNetwork(["world", "f1"], {"f1": LinkSpec(50, 5)}) as net:
        subprocess.run(net.prefix("f1") + ["ping", "-c1", net.address("world")])

Names are unique per process and network (``fc<pid>n<k>_<host>``), so parallel runs do not
collide; :meth:`TestNetwork.close` (also on exceptions, Ctrl-C and interpreter exit) removes
every namespace it created, and :func:`remove_stale` removes those of dead processes.
"""

from __future__ import annotations

import argparse
import atexit
import heapq
import itertools
import os
import random
import re
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

SUBNET = "10.213.0"          # project-private test range, only ever inside our namespaces
PREFIX_LEN = 24
HOST_IFACE = "eth0"
_PREFIX = "fc"
_NAME_RE = re.compile(rf"^{_PREFIX}(\d+)n\d+_")
_counter = itertools.count()
BACKENDS = ("auto", "netem", "userspace")


class NetnsUnavailable(RuntimeError):
    """The test network cannot be built here; the message says why (not root, no iproute2, ...)."""


@dataclass(frozen=True)
class LinkSpec:
    """Impairment of one host's link to the hub, applied in each direction.

    Attributes:
        delay_ms: one-way delay added per direction (ms, >= 0).
        loss_pct: probability that a frame is dropped per direction (%, 0..100).
    """

    delay_ms: float = 0.0
    loss_pct: float = 0.0

    def __post_init__(self) -> None:
        if not (self.delay_ms >= 0.0) or not (0.0 <= self.loss_pct <= 100.0):
            raise ValueError(f"LinkSpec: delay_ms must be >= 0 and loss_pct in [0, 100], got "
                             f"{self.delay_ms}, {self.loss_pct}")

    @property
    def impaired(self) -> bool:
        return self.delay_ms > 0.0 or self.loss_pct > 0.0


# --------------------------------------------------------------------------------------------
# availability


def _run(argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise NetnsUnavailable(f"'{' '.join(argv)}' failed: {proc.stderr.strip() or proc.returncode}")
    return proc


def _ip_netns_list() -> list[str]:
    out = _run(["ip", "netns", "list"], check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def check_base() -> None:
    """Raise :class:`NetnsUnavailable` unless root with iproute2 and network namespaces."""
    if os.geteuid() != 0:
        raise NetnsUnavailable("network namespaces need root (euid is %d)" % os.geteuid())
    if shutil.which("ip") is None:
        raise NetnsUnavailable("iproute2 ('ip') is not installed")


_netem_cache: str | None = None


def netem_problem() -> str | None:
    """None if ``tc netem`` works on a veth here, else the reason (probed once per process)."""
    global _netem_cache
    if _netem_cache is not None:
        return _netem_cache or None
    check_base()
    if shutil.which("tc") is None:
        _netem_cache = "tc (iproute2) is not installed"
        return _netem_cache
    ns = f"{_PREFIX}{os.getpid()}n{next(_counter)}_probe"
    try:
        _run(["ip", "netns", "add", ns])
        _run(["ip", "-n", ns, "link", "add", "name", "pa", "type", "veth", "peer", "name", "pb"])
        proc = _run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", "pa", "root",
                     "netem", "delay", "1ms"], check=False)
        if proc.returncode != 0:
            msg = proc.stderr.strip()
            if "unknown" in msg.lower():
                msg = ("the kernel has no netem qdisc (sch_netem missing: CONFIG_NET_SCH_NETEM "
                       f"not set or module not loaded; tc said: {msg})")
            _netem_cache = f"tc netem unavailable: {msg}"
        else:
            _netem_cache = ""
    finally:
        _run(["ip", "netns", "del", ns], check=False)
    return _netem_cache or None


def choose_backend(impair: str = "auto") -> str:
    """``netem`` or ``userspace`` for ``impair`` in :data:`BACKENDS`.

    Raises:
        NetnsUnavailable: not root / no iproute2, or ``netem`` requested and missing.
    """
    if impair not in BACKENDS:
        raise ValueError(f"impair must be one of {', '.join(BACKENDS)}, got {impair!r}")
    check_base()
    problem = netem_problem()
    if impair == "netem" and problem:
        raise NetnsUnavailable(problem)
    if impair == "userspace":
        return "userspace"
    return "userspace" if problem else "netem"


def remove_stale() -> list[str]:
    """Delete test namespaces (``fc<pid>n<k>_*``) whose creating process is gone; their names."""
    removed = []
    for ns in _ip_netns_list():
        m = _NAME_RE.match(ns)
        if m is None:
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            continue
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        _kill_namespace_processes(ns)
        _run(["ip", "netns", "del", ns], check=False)
        removed.append(ns)
    return removed


def _kill_namespace_processes(ns: str) -> None:
    pids = _run(["ip", "netns", "pids", ns], check=False).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


# --------------------------------------------------------------------------------------------
# the network


class TestNetwork:
    """Namespaces ``hosts`` joined through a hub namespace; a context manager that cleans up.

    Args:
        hosts: host names (letters, digits, '_'; e.g. ``["world", "f1", "f2"]``).
        links: impairment per host (hosts not listed: unimpaired).
        impair: ``auto`` (netem if the kernel has it, else userspace), ``netem`` or
            ``userspace``.

    Raises:
        NetnsUnavailable: not root, iproute2 missing, or the requested backend is missing.
    """

    __test__ = False   # not a pytest test class

    def __init__(self, hosts: Sequence[str], links: Mapping[str, LinkSpec] | None = None,
                 impair: str = "auto") -> None:
        if len(set(hosts)) != len(hosts) or not hosts or len(hosts) > 200:
            raise ValueError(f"hosts must be 1..200 distinct names, got {list(hosts)}")
        bad = [h for h in hosts if not re.fullmatch(r"[A-Za-z0-9_]{1,20}", h)]
        unknown = sorted(set(links or {}) - set(hosts))
        if bad or unknown:
            raise ValueError(f"bad host names {bad} / links for unknown hosts {unknown}")
        self.backend = choose_backend(impair)
        self.hosts = list(hosts)
        self.links = {h: (links or {}).get(h, LinkSpec()) for h in self.hosts}
        self.tag = f"{_PREFIX}{os.getpid()}n{next(_counter)}"
        self.hub = f"{self.tag}_hub"
        self.created: list[str] = []
        self.emulator: subprocess.Popen | None = None
        self._closed = False
        remove_stale()
        atexit.register(self.close)
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    # --- names -------------------------------------------------------------------------------
    def ns(self, host: str) -> str:
        """Namespace name of ``host``."""
        self._check_host(host)
        return f"{self.tag}_{host}"

    def address(self, host: str) -> str:
        """IPv4 address of ``host`` on the test network (inside its namespace only)."""
        self._check_host(host)
        return f"{SUBNET}.{10 + self.hosts.index(host)}"

    def prefix(self, host: str) -> list[str]:
        """argv prefix that runs a command inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.ns(host)]

    def exec(self, host: str, argv: Sequence[str], **kwargs) -> subprocess.CompletedProcess:
        """``subprocess.run`` of ``argv`` inside ``host``'s namespace."""
        return subprocess.run(self.prefix(host) + list(argv), **kwargs)

    def popen(self, host: str, argv: Sequence[str], **kwargs) -> subprocess.Popen:
        """``subprocess.Popen`` of ``argv`` inside ``host``'s namespace."""
        return subprocess.Popen(self.prefix(host) + list(argv), **kwargs)

    def dds_env(self, host: str, base: Mapping[str, str] | None = None,
                domain_id: int | str | None = None) -> dict[str, str]:
        """Environment for a ROS 2 process on ``host``: static peers = every other host.

        ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (no multicast) with ``ROS_STATIC_PEERS`` set
        to the other hosts' test addresses, so discovery is unicast to exactly those addresses.
        ``FASTDDS_BUILTIN_TRANSPORTS``/SHM: see :func:`fastdds_udp_profile`.
        """
        env = dict(os.environ if base is None else base)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_STATIC_PEERS"] = ";".join(self.address(h) for h in self.hosts if h != host)
        if domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(domain_id)
        env.setdefault("ROS_DOMAIN_ID", "42")
        return env

    def _check_host(self, host: str) -> None:
        if host not in self.hosts:
            raise KeyError(f"unknown host {host!r}; hosts are {self.hosts}")

    # --- build / teardown ----------------------------------------------------------------------
    def _add_ns(self, name: str) -> None:
        _run(["ip", "netns", "add", name])
        self.created.append(name)
        ex = ["ip", "netns", "exec", name]
        _run(["ip", "-n", name, "link", "set", "lo", "up"])
        for key in ("all", "default"):
            _run(ex + ["sysctl", "-qw", f"net.ipv6.conf.{key}.disable_ipv6=1"], check=False)

    def _build(self) -> None:
        self._add_ns(self.hub)
        hub = ["ip", "-n", self.hub]
        if self.backend == "netem":
            _run(hub + ["link", "add", "name", "br0", "type", "bridge"])
            _run(hub + ["link", "set", "br0", "up"])
        for i, h in enumerate(self.hosts):
            ns = self.ns(h)
            self._add_ns(ns)
            port = f"p{i}"
            _run(hub + ["link", "add", "name", port, "type", "veth", "peer", "name", HOST_IFACE,
                        "netns", ns])
            _run(["ip", "-n", ns, "addr", "add", f"{self.address(h)}/{PREFIX_LEN}",
                  "dev", HOST_IFACE])
            _run(["ip", "-n", ns, "link", "set", HOST_IFACE, "up"])
            # multicast (only for ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) stays on the test link
            _run(["ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", HOST_IFACE])
            if self.backend == "netem":
                _run(hub + ["link", "set", port, "master", "br0"])
            _run(hub + ["link", "set", port, "up"])
            if self.backend == "userspace" and shutil.which("ethtool"):
                # frames leave the host stack with complete checksums (the switch also fixes them)
                _run(["ip", "netns", "exec", ns, "ethtool", "-K", HOST_IFACE, "tx", "off"],
                     check=False)
            spec = self.links[h]
            if self.backend == "netem" and spec.impaired:
                for where, dev in ((ns, HOST_IFACE), (self.hub, port)):
                    _run(["ip", "netns", "exec", where, "tc", "qdisc", "add", "dev", dev, "root",
                          "netem", "delay", f"{spec.delay_ms}ms", "loss", f"{spec.loss_pct}%"])
        self._static_neighbours()
        if self.backend == "userspace":
            self._start_emulator()

    def _static_neighbours(self) -> None:
        """Permanent ARP entries for every host in every host namespace: the impaired links then
        drop data, never the address resolution (a lost ARP exchange would stall a peer ~1 s)."""
        macs = {}
        for h in self.hosts:
            out = _run(["ip", "-n", self.ns(h), "-o", "link", "show", HOST_IFACE]).stdout
            macs[h] = out.split("link/ether", 1)[1].split()[0]
        for h in self.hosts:
            for other in self.hosts:
                if other != h:
                    _run(["ip", "-n", self.ns(h), "neigh", "replace", self.address(other),
                          "lladdr", macs[other], "dev", HOST_IFACE, "nud", "permanent"])

    def _start_emulator(self) -> None:
        argv = [sys.executable, "-m", "support.netns", "emulate"]
        for i, h in enumerate(self.hosts):
            s = self.links[h]
            argv += ["--port", f"p{i}:{s.delay_ms}:{s.loss_pct}"]
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.emulator = subprocess.Popen(
            ["ip", "netns", "exec", self.hub, *argv], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env)
        line = self.emulator.stdout.readline()
        if line.strip() != "ready":
            err = self.emulator.stderr.read() if self.emulator.poll() is not None else ""
            raise NetnsUnavailable(f"userspace link emulator did not start: {line.strip()} {err}")

    def emulator_stats(self) -> dict[str, int]:
        """Stop-free snapshot is not available; returns the stats printed at close (userspace)."""
        return dict(getattr(self, "_stats", {}))

    def close(self) -> None:
        """Stop the emulator and every process left in the namespaces; delete the namespaces."""
        if self._closed:
            return
        self._closed = True
        if self.emulator is not None and self.emulator.poll() is None:
            self.emulator.send_signal(signal.SIGTERM)
            try:
                out, _ = self.emulator.communicate(timeout=5)
                for line in out.splitlines():
                    if line.startswith("stats "):
                        self._stats = {k: int(v) for k, v in
                                       (kv.split("=") for kv in line.split()[1:])}
            except subprocess.TimeoutExpired:
                self.emulator.kill()
                self.emulator.wait()
        for ns in reversed(self.created):
            _kill_namespace_processes(ns)
            _run(["ip", "netns", "del", ns], check=False)
        self.created.clear()
        try:
            atexit.unregister(self.close)
        except Exception:
            pass

    def __enter__(self) -> "TestNetwork":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def namespaces_of_this_process() -> list[str]:
    """Test namespaces that this process created and that still exist."""
    return [ns for ns in _ip_netns_list() if ns.startswith(f"{_PREFIX}{os.getpid()}n")]


# --------------------------------------------------------------------------------------------
# userspace link emulator (runs inside the hub namespace)

_ETH_P_ALL = 0x0003
_PACKET_OUTGOING = 4


def _fix_udp_checksum(frame: bytes) -> bytes:
    """Zero the UDP checksum of an IPv4 (first-fragment) frame: 'no checksum', always valid.

    Frames captured on a veth may carry a partial (offloaded) checksum; re-sent as-is they would
    be dropped by the receiver.
    """
    if len(frame) < 42 or frame[12:14] != b"\x08\x00" or frame[23] != 17:
        return frame
    if struct.unpack_from("!H", frame, 20)[0] & 0x1FFF:     # not the first fragment
        return frame
    ihl = (frame[14] & 0x0F) * 4
    off = 14 + ihl + 6
    if off + 2 > len(frame):
        return frame
    buf = bytearray(frame)
    buf[off:off + 2] = b"\x00\x00"
    return bytes(buf)


def emulate(ports: Sequence[tuple[str, float, float]], seed: int | None = None) -> dict[str, int]:
    """Switch frames between the interfaces ``ports`` = [(ifname, delay_ms, loss_pct)].

    A learning switch (unicast to the learned port, flood otherwise); every traversal of a port
    link costs its delay and an independent loss draw, frames keep their order. Runs until
    SIGTERM/SIGINT; returns counters ``{rx, tx, dropped}``.
    """
    rng = random.Random(seed)
    socks, delay, loss = [], [], []
    for name, d, lp in ports:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(_ETH_P_ALL))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        s.bind((name, 0))
        s.setblocking(False)
        socks.append(s)
        delay.append(float(d) * 1e-3)
        loss.append(float(lp) * 1e-2)
    by_fd = {s.fileno(): i for i, s in enumerate(socks)}
    poller = select.epoll()
    for s in socks:
        poller.register(s.fileno(), select.EPOLLIN)
    macs: dict[bytes, int] = {}
    heap: list[tuple[float, int, int, bytes]] = []
    seq = itertools.count()
    stats = {"rx": 0, "tx": 0, "dropped": 0}
    running = [True]

    def stop(*_):
        running[0] = False
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

    def send(j: int, frame: bytes) -> None:
        try:
            socks[j].send(frame)
            stats["tx"] += 1
        except OSError:
            stats["dropped"] += 1

    print("ready", flush=True)
    while running[0]:
        now = time.monotonic()
        timeout = max(0.0, heap[0][0] - now) if heap else 0.2
        try:
            # epoll rounds to ms; round up so a frame never leaves early
            events = poller.poll(timeout + 0.0005 if heap else timeout)
        except InterruptedError:
            events = []
        for fd, _ in events:
            i = by_fd[fd]
            while True:
                try:
                    frame, addr = socks[i].recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                if addr[2] == _PACKET_OUTGOING:
                    continue
                stats["rx"] += 1
                macs[frame[6:12]] = i
                if loss[i] and rng.random() < loss[i]:
                    stats["dropped"] += 1
                    continue
                dst = frame[0:6]
                targets = ([macs[dst]] if not dst[0] & 1 and dst in macs
                           else [j for j in range(len(socks)) if j != i])
                frame = _fix_udp_checksum(frame)
                t_in = time.monotonic()
                for j in targets:
                    if j == i:
                        continue
                    if loss[j] and rng.random() < loss[j]:
                        stats["dropped"] += 1
                        continue
                    d = delay[i] + delay[j]
                    if d <= 0.0:
                        send(j, frame)
                    else:
                        heapq.heappush(heap, (t_in + d, next(seq), j, frame))
        now = time.monotonic()
        while heap and heap[0][0] <= now:
            _, _, j, frame = heapq.heappop(heap)
            send(j, frame)
    print("stats " + " ".join(f"{k}={v}" for k, v in stats.items()), flush=True)
    return stats


def _main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m support.netns")
    sub = parser.add_subparsers(dest="cmd", required=True)
    em = sub.add_parser("emulate", help="userspace link emulator (run inside the hub namespace)")
    em.add_argument("--port", action="append", required=True, help="IFNAME:DELAY_MS:LOSS_PCT")
    em.add_argument("--seed", type=int, default=None)
    sub.add_parser("clean", help="remove test namespaces of dead processes")
    args = parser.parse_args(argv)
    if args.cmd == "clean":
        for ns in remove_stale():
            print(f"removed {ns}")
        return 0
    ports = []
    for p in args.port:
        name, d, lp = p.split(":")
        ports.append((name, float(d), float(lp)))
    emulate(ports, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
