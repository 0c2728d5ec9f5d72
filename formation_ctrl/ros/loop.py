"""The one event loop of every node process (:class:`NodeLoop`)."""

from __future__ import annotations

import math
import time
from typing import Any, Iterable

from formation_ctrl import shutdown

STOP_POLL = 0.1      # s: longest single wait of NodeLoop.spin, so a stop is honoured within it
SERVICE_POLL = 0.1   # s: how often a NodeLoop looks for service requests and due timers


class NodeLoop:
    """The one event loop of every node process: one persistent rclpy wait set over the given
    subscriptions; it blocks until one is ready and takes only the ready ones (every message
    waiting on a ready subscription, each through its callback).

    rclpy's executor rebuilds its wait set and a generator of handlers per callback, the
    dominant per-message cost of a node (measured: README "Performance of the DDS runtime").
    Services (the parameter services of
    ``ros2 param``) and timers are not in that wait set (a batched process has six services
    per node: adding them to every wait would cost more than the messages): every
    :data:`SERVICE_POLL` s a second wait set over them is polled (no wait), and only if one is
    ready an executor serves it (``spin_once(0)``), so their rclpy semantics stay; a request
    or a timer is late by at most that. Subscriptions not listed (e.g. the ``/clock`` of
    ``use_sim_time``) never wake the loop; :meth:`take` reads one on demand. Entities created
    after the loop are not waited on.

    Args:
        nodes: the process's nodes (one context).
        subscriptions: what wakes the loop (default: every subscription of ``nodes``).
    """

    def __init__(self, nodes: Iterable[Any], subscriptions: Iterable[Any] | None = None) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.nodes = list(nodes)
        subs = (list(subscriptions) if subscriptions is not None
                else [s for node in self.nodes for s in node.subscriptions])
        self.context = self.nodes[0].context
        self._subs = {s.handle.pointer: (s.handle, s.msg_type, s.raw, s.callback) for s in subs}
        self._sub_handles = [s.handle for s in subs]
        self._wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, self.context.handle)
        self._services = [s.handle for node in self.nodes for s in node.services]
        self._timers = [t.handle for node in self.nodes for t in node.timers]
        self._service_set = _rclpy.WaitSet(0, 0, len(self._timers), 0, len(self._services), 0,
                                           self.context.handle)
        self._next_poll = 0.0
        self._executor: Any = None

    def spin_once(self, timeout: float) -> int:
        """Wait at most ``timeout`` s (0: poll) for a ready subscription and take what is
        ready; then serve services and timers if :data:`SERVICE_POLL` s passed since the last
        look.

        Returns:
            Number of messages taken.
        """
        ws = self._wait_set
        ws.clear_entities()
        for handle in self._sub_handles:
            ws.add_subscription(handle)
        ws.wait(max(0, int(timeout * 1e9)))
        handled = 0
        for pointer in ws.get_ready_entities("subscription"):
            handle, msg_type, raw, callback = self._subs[pointer]
            while (info := handle.take_message(msg_type, raw)) is not None:
                callback(info[0])
                handled += 1
        if (self._services or self._timers) and time.monotonic() >= self._next_poll:
            self._next_poll = time.monotonic() + SERVICE_POLL
            self._serve()
        return handled

    def _serve(self) -> None:
        """Ready service requests and timers (no wait): the executor runs them."""
        ws = self._service_set
        ws.clear_entities()
        for handle in self._timers:
            ws.add_timer(handle)
        for handle in self._services:
            ws.add_service(handle)
        ws.wait(0)
        work = len(ws.get_ready_entities("timer")) + len(ws.get_ready_entities("service"))
        if work and self._executor is None:
            from rclpy.executors import SingleThreadedExecutor
            self._executor = SingleThreadedExecutor(context=self.context)
            for node in self.nodes:
                self._executor.add_node(node)
        for _ in range(work):
            self._executor.spin_once(timeout_sec=0.0)

    def running(self) -> bool:
        """True until a stop is requested (signal) or the nodes' context is shut down."""
        return not shutdown.requested() and self.context.ok()

    def spin(self, until: Any = None, after: Any = None, timeout: float = math.inf) -> bool:
        """Handle what arrives until ``until()`` is true (returns True), ``timeout`` s pass, a
        stop is requested or the context is shut down (False). ``after()`` runs after every
        wake (a batch of messages, or a wait of at most :data:`STOP_POLL` s). A signal never
        interrupts an iteration; a stop is honoured within :data:`STOP_POLL` s."""
        deadline = time.monotonic() + timeout
        with shutdown.polled():
            while until is None or not until():
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.running():
                    return False
                self.spin_once(min(remaining, STOP_POLL))
                if after is not None:
                    after()
        return True

    @staticmethod
    def take(subscriptions: Iterable[Any]) -> int:
        """Take every message waiting on ``subscriptions`` now (no wait) through each one's
        callback; for subscriptions read on demand rather than waited on. Returns the count."""
        handled = 0
        for sub in subscriptions:
            while (info := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                sub.callback(info[0])
                handled += 1
        return handled
