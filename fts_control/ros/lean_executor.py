"""An rclpy executor whose wait pass costs little Python: the slow thread of the real-time loop (issue 12).

rclpy's :class:`~rclpy.executors.SingleThreadedExecutor` rebuilds its wait set on every pass: it gathers the
entities of every node, enters each handle in a fresh ``ExitStack``, makes a new ``WaitSet``, adds every entity,
waits, then walks every entity again.  The composed cell's three nodes have ~110 entities (50 of them the QoS
event handlers of their publishers and subscriptions), so one pass is 0.2-0.45 ms of Python here with nothing
ready, and a handled callback costs two or three passes (each handler triggers the executor's guard condition
twice).  In the real-time loop that Python runs on the hot thread's CPU and holds the GIL at its wake-ups:
measured per missing latch (composed, rate 1.0, quiet, 2026-12-23), 55 % fell inside the executor's own
Python, against 25 % inside the slow thread's jobs and 10 % inside callbacks.

:class:`LeanExecutor` keeps rclpy's semantics (the same handlers, tasks, callback groups, timeouts, the same
``spin_once`` / ``wait_for_ready_callbacks``) and caches what does not change between passes: the entity lists,
their handles (entered once, left at the next rebuild), their pointers and one ``WaitSet``.  The cache is rebuilt
when an entity is created or destroyed (a node wakes its executor then: :meth:`LeanExecutor.wake`) or a node is
added or removed.  A callback group is asked once a pass whether it may run: rclpy's groups and
:class:`~fts_control.ros.inline_loop.InlineOnly` answer for the group, not per entity (a mutually exclusive group
running nothing, a reentrant one always).  The QoS event handlers join the wait set once a second.

Adapted from ``rclpy.executors.Executor._wait_for_ready_callbacks`` (rclpy 7.1, Jazzy; Apache-2.0), whose
private helpers (``_make_handler``, ``_take_*``, ``_tasks``) it calls: :func:`take_over` falls back to the stock
executor, with a log line, when the rclpy at hand lacks them.
"""
from __future__ import annotations

import time
from contextlib import ExitStack
from typing import Callable

from rclpy.exceptions import InvalidHandle
from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
    TimeoutObject,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.utilities import timeout_sec_to_nsec

#: how often the waitables (the QoS event handlers) are in the wait set, ns
EVENTS_PERIOD_NS = 1_000_000_000
_METHODS = ("_make_handler", "_take_timer", "_take_subscription", "_take_client", "_take_service",
            "_take_guard_condition", "_take_waitable")
_FIELDS = ("_tasks", "_tasks_lock", "_guard", "_sigint_gc", "_is_shutdown", "_context")


def supported() -> bool:
    """The private helpers of rclpy's executor this one calls are there (rclpy 7.1 has them)."""
    return all(callable(getattr(SingleThreadedExecutor, n, None)) for n in _METHODS)


def take_over(stock, log: Callable[[str], None]) -> SingleThreadedExecutor:
    """A :class:`LeanExecutor` with the nodes of ``stock`` moved to it; ``stock`` itself when this rclpy lacks
    what it needs (logged)."""
    if not supported():
        log("realtime: this rclpy's executor lacks the helpers the lean executor calls: the stock executor serves "
            "the slow thread (its wait pass costs the hot path more)")
        return stock
    lean = LeanExecutor(context=stock.context)
    missing = [n for n in _FIELDS if not hasattr(lean, n)]
    if missing:
        log(f"realtime: this rclpy's executor has no {', '.join(missing)}: the stock executor serves the slow thread")
        lean.shutdown()
        return stock
    for node in stock.get_nodes():
        lean.add_node(node)               # (a node has one executor: this removes it from the stock one)
    return lean


def give_back(lean, stock) -> None:
    """The nodes back to ``stock`` after the loop; ``lean`` shut down (its handles left)."""
    if lean is stock:
        return
    for node in lean.get_nodes():
        stock.add_node(node)
    lean.shutdown()


class _Cache:
    """The entities of a set of nodes, their handles entered, and one wait set sized for them."""

    __slots__ = ("nodes", "stack", "subs", "timers", "clients", "services", "guards", "waitables", "wait_set",
                 "own_guards")

    def __init__(self, executor: LeanExecutor, nodes: list) -> None:
        self.nodes = frozenset(nodes)
        self.stack = ExitStack()
        self.subs, self.timers, self.clients, self.services, self.guards = [], [], [], [], []
        self.waitables: list = []
        kinds = (("subscriptions", self.subs), ("timers", self.timers), ("clients", self.clients),
                 ("services", self.services), ("guards", self.guards))
        try:
            for node in nodes:
                for attr, into in kinds:
                    for e in getattr(node, attr):
                        try:
                            self.stack.enter_context(e.handle)
                        except InvalidHandle:         # destroyed meanwhile: not waited on
                            continue
                        into.append((e, e.handle, e.handle.pointer, node))
                for w in node.waitables:
                    try:
                        self.stack.enter_context(w)
                    except InvalidHandle:
                        continue
                    self.waitables.append((w, node))
            own = []
            for g in (executor._guard, executor._sigint_gc):
                if g is not None:
                    self.stack.enter_context(g.handle)
                    own.append(g.handle)
            self.own_guards = own
            self.stack.enter_context(executor._context.handle)
            n_events = sum(w.get_num_entities().num_events for w, _ in self.waitables)
            extra = [w.get_num_entities() for w, _ in self.waitables]
            self.wait_set = _rclpy.WaitSet(
                len(self.subs) + sum(x.num_subscriptions for x in extra),
                len(self.guards) + len(own) + sum(x.num_guard_conditions for x in extra),
                len(self.timers) + sum(x.num_timers for x in extra),
                len(self.clients) + sum(x.num_clients for x in extra),
                len(self.services) + sum(x.num_services for x in extra),
                n_events, executor._context.handle)
        except BaseException:
            self.stack.close()
            raise

    def close(self) -> None:
        self.wait_set = None
        self.stack.close()


class LeanExecutor(SingleThreadedExecutor):
    """:class:`~rclpy.executors.SingleThreadedExecutor` with its wait set cached between passes (see the module)."""

    def __init__(self, *, context=None) -> None:
        super().__init__(context=context)
        self._dirty = True
        self._cache: _Cache | None = None
        self.rebuilds = 0
        self.passes = 0
        self._events_due = 0

    def wake(self) -> None:
        """An entity was created or destroyed (nodes call this then): the cache is rebuilt at the next pass."""
        self._dirty = True
        super().wake()

    def add_node(self, node) -> bool:
        self._dirty = True
        return super().add_node(node)

    def remove_node(self, node) -> None:
        self._dirty = True
        super().remove_node(node)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        done = super().shutdown(timeout_sec)
        self._drop_cache()
        return done

    def _drop_cache(self) -> None:
        if self._cache is not None:
            self._cache.close()
            self._cache = None

    def _cached(self, nodes: list) -> _Cache:
        c = self._cache
        if c is None or self._dirty or c.nodes != frozenset(nodes):
            self._drop_cache()            # leave the old handles first: a destroyed entity goes now
            self._dirty = False
            c = self._cache = _Cache(self, nodes)
            self.rebuilds += 1
        return c

    def _wait_for_ready_callbacks(self, timeout_sec: float | TimeoutObject | None = None, nodes: list | None = None,
                                  condition: Callable[[], bool] = lambda: False):
        """rclpy's generator of ready callbacks (same contract), over the cached wait set."""
        timeout_nsec = timeout_sec_to_nsec(
            timeout_sec.timeout if isinstance(timeout_sec, TimeoutObject) else timeout_sec)
        deadline = time.monotonic_ns() + timeout_nsec if timeout_nsec > 0 else None
        yielded_work = False
        free: dict = {}                   # callback group -> it may run its entities now (asked once a pass)

        def ok(e) -> bool:
            if e._executor_event:
                return False
            g = e.callback_group
            f = free.get(g)
            if f is None:
                f = free[g] = g.can_execute(e)
            return f
        while not yielded_work and not self._is_shutdown and not condition():
            nodes_to_use = self.get_nodes() if nodes is None else nodes
            with self._tasks_lock:
                tasks = list(self._tasks)
            if tasks:                     # tasks in progress first (as rclpy)
                for task, entity, node in reversed(tasks):
                    if not task.executing() and not task.done() and (node is None or node in nodes_to_use):
                        yielded_work = True
                        yield task, entity, node
                with self._tasks_lock:
                    self._tasks = [t for t in self._tasks if not t[0].done() and not t[0].cancelled()]
            c = self._cached(nodes_to_use)
            ws = c.wait_set
            ws.clear_entities()
            free.clear()
            for entities, add in ((c.subs, ws.add_subscription), (c.clients, ws.add_client),
                                  (c.services, ws.add_service), (c.timers, ws.add_timer)):
                for e, h, _p, _n in entities:
                    if ok(e):
                        add(h)
            for e, h, _p, _n in c.guards:
                if ok(e):
                    if e._executor_triggered:
                        e.trigger()       # triggered but not handled: again (as rclpy)
                    ws.add_guard_condition(h)
            for h in c.own_guards:
                ws.add_guard_condition(h)
            added = []
            now_ns = time.monotonic_ns()
            if now_ns >= self._events_due:
                # the QoS event handlers (incompatible QoS or type: a log line) hold their event until taken: once
                # a second is soon enough, and they are 40 of the cell's ~80 entities
                self._events_due = now_ns + EVENTS_PERIOD_NS
                for w, node in c.waitables:
                    if ok(w):
                        w.add_to_wait_set(ws)
                        added.append((w, node))
            if deadline is None:
                wait_ns = timeout_nsec    # -1 (forever) or 0
            else:
                wait_ns = max(deadline - time.monotonic_ns(), 0)
            ws.wait(wait_ns)
            self.passes += 1
            if self._is_shutdown:
                raise ShutdownException()
            if not self._context.ok():
                raise ExternalShutdownException()
            subs_ready = ws.get_ready_entities("subscription")
            guards_ready = ws.get_ready_entities("guard_condition")
            timers_ready = ws.get_ready_entities("timer")
            clients_ready = ws.get_ready_entities("client")
            services_ready = ws.get_ready_entities("service")
            for e, _h, p, _n in c.guards:
                if p in guards_ready:
                    e._executor_triggered = True
            for w, node in added:
                if w.is_ready(ws) and w.callback_group.can_execute(w):
                    yielded_work = True
                    yield self._make_handler(w, node, self._take_waitable), w, node
            if timers_ready:
                for e, h, p, node in c.timers:
                    if p in timers_ready and h.is_timer_ready() and e.callback_group.can_execute(e):
                        yielded_work = True
                        yield self._make_handler(e, node, self._take_timer), e, node
            if subs_ready:
                for e, _h, p, node in c.subs:
                    if p in subs_ready and e.callback_group.can_execute(e):
                        yielded_work = True
                        yield self._make_handler(e, node, self._take_subscription), e, node
            for e, _h, _p, node in c.guards:
                if e._executor_triggered and e.callback_group.can_execute(e):
                    yielded_work = True
                    yield self._make_handler(e, node, self._take_guard_condition), e, node
            if clients_ready:
                for e, _h, p, node in c.clients:
                    if p in clients_ready and e.callback_group.can_execute(e):
                        yielded_work = True
                        yield self._make_handler(e, node, self._take_client), e, node
            if services_ready:
                for e, _h, p, node in c.services:
                    if p in services_ready and e.callback_group.can_execute(e):
                        yielded_work = True
                        yield self._make_handler(e, node, self._take_service), e, node
            if timeout_nsec == 0 or deadline is not None and not yielded_work and time.monotonic_ns() >= deadline:
                raise TimeoutException()
        if self._is_shutdown:
            raise ShutdownException()
        if condition():
            raise ConditionReachedException()
