"""A wait-set loop in place of rclpy's executor for the nodes' fast path (issue 16 item 8).

rclpy's executors build a new wait set on every wake-up (every entity of the node walked,
its handle entered, a timeout timer created), wrap each callback in a Task and, multi-threaded,
hand it to a thread pool: on a 100 Hz node that was most of its CPU (bench/rclpy.py
--per-message). `WaitLoop` keeps one `rclpy` wait set while the node's entities stay the same,
and calls each ready callback directly, in the calling thread: subscriptions (raw or not),
timers, services and guard conditions of the node, except the services of the callback groups
given to `side` (the parameter services), which `SideLoop` answers in a thread of their own,
so that they answer while a step runs. Neither waits on the nodes' waitables (QoS event
handlers: the run's endpoints have none, node.py). Entities are created and destroyed only
from callbacks of the loop itself (configure, cleanup, the plant's wall timer), so a handle
is valid while it waits; a callback that changes the node's entities ends the wake-up and the
next one builds the wait set anew. Imports rclpy: load it only where ROS 2 is sourced.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

SIDE_WAIT_S = 0.5  # the side thread's longest wait (how soon it sees the end)


def _entities(node: Any, keep: Callable[[Any], bool]) -> tuple[tuple, tuple, tuple, tuple]:
    """(subscriptions, timers, services, guard conditions) of `node` that `keep` takes."""
    return (tuple(s for s in node.subscriptions if keep(s)), tuple(t for t in node.timers if keep(t)),
            tuple(s for s in node.services if keep(s)), tuple(g for g in node.guards if keep(g)))


def _generation(node: Any) -> tuple:
    """Changes whenever an entity of `node` is created or destroyed (cheap: after every
    callback): the lengths and last entities of rclpy.node.Node's entity lists."""
    lists = (node._subscriptions, node._timers, node._services, node._guards)
    return tuple((len(x), id(x[-1]) if x else 0) for x in lists)


class WaitLoop:
    """Spins one node's entities (but those of `side` groups' services) in the calling thread."""

    def __init__(self, node: Any, side: tuple[Any, ...] = ()):
        self.node, self.context = node, node.context
        self.side = SideLoop(node, side) if side else None
        self._keep = lambda e: not (hasattr(e, "srv_type") and e.callback_group in side)  # a side service
        self._gen: tuple | None = None
        self._sig: tuple = ((), (), (), ())
        self._wait_set: Any = None
        # each entity by its handle's pointer, as the wait set names the ready ones
        self._subs: dict[int, Any] = {}
        self._timers: dict[int, Any] = {}
        self._services: dict[int, Any] = {}
        self._guards: dict[int, Any] = {}
        self.wakeups = 0  # for bench/rclpy.py

    def _rebuild(self, gen: tuple) -> None:
        """The wait set and the entity maps anew: the node gained or lost an entity."""
        self._gen = gen
        subs, timers, services, guards = self._sig = _entities(self.node, self._keep)
        self._wait_set = _rclpy.WaitSet(len(subs), len(guards), len(timers), 0, len(services), 0,
                                        self.context.handle)
        self._subs = {s.handle.pointer: s for s in subs}
        self._timers = {t.handle.pointer: t for t in timers}
        self._services = {s.handle.pointer: s for s in services}
        self._guards = {g.handle.pointer: g for g in guards}

    def spin_once(self, timeout_sec: float) -> None:
        """Wait up to `timeout_sec` for work and do all of it that is ready."""
        gen = _generation(self.node)
        if gen != self._gen:
            self._rebuild(gen)
        ws = self._wait_set
        ws.clear_entities()
        subs, timers, services, guards = self._sig
        for s in subs:
            ws.add_subscription(s.handle)
        for t in timers:
            ws.add_timer(t.handle)
        for s in services:
            ws.add_service(s.handle)
        for g in guards:
            ws.add_guard_condition(g.handle)
        ws.wait(int(timeout_sec * 1e9))
        if not self.context.ok():
            raise ExternalShutdownException()
        self.wakeups += 1
        ready_timers = ws.get_ready_entities("timer")
        ready_subs = ws.get_ready_entities("subscription")
        ready_services = ws.get_ready_entities("service")
        ready_guards = ws.get_ready_entities("guard_condition")
        for p in ready_timers:
            tmr = self._timers[p]
            if tmr.handle.is_timer_ready():  # rcl reports a cancelled timer as ready
                tmr.handle.call_timer()
                tmr.callback()
                if self._changed():
                    return
        for p in ready_subs:
            sub = self._subs[p]
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is not None:
                if sub._callback_type is Subscription.CallbackType.MessageOnly:
                    sub.callback(taken[0])
                else:
                    sub.callback(*taken)
                if self._changed():
                    return
        for p in ready_services:
            if not _serve(self._services[p]) or self._changed():
                return
        for p in ready_guards:
            self._guards[p].callback()
            if self._changed():
                return

    def _changed(self) -> bool:
        return _generation(self.node) != self._gen

    def shutdown(self) -> None:
        if self.side is not None:
            self.side.stop()


def _serve(srv: Any) -> bool:
    """Take one request of service `srv` and answer it; False if there was none."""
    request, header = srv.handle.service_take_request(srv.srv_type.Request)
    if header is None:
        return False
    srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
    return True


class SideLoop:
    """The services of `groups` (the parameter services), answered in a thread of their own."""

    def __init__(self, node: Any, groups: tuple[Any, ...]):
        self.node, self.groups = node, groups
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vshp-services", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        context = self.node.context
        while not self._stop.is_set() and context.ok():
            services = tuple(s for s in self.node.services if s.callback_group in self.groups)
            ws = _rclpy.WaitSet(0, 0, 0, 0, len(services), 0, context.handle)
            ws.clear_entities()
            for s in services:
                ws.add_service(s.handle)
            try:
                ws.wait(int(SIDE_WAIT_S * 1e9))
            except _rclpy.RCLError:  # the context shut down while it waited
                return
            ready = set(ws.get_ready_entities("service"))
            for s in services:
                if s.handle.pointer in ready:
                    _serve(s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2 * SIDE_WAIT_S)
