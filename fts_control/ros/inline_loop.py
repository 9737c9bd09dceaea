"""The inline hot loop: a WaitSet and ``take_message`` over the per-sample subscriptions.

Measured with rclpy 7.1 on the 2-core machine: dispatching one callback through an
executor costs 50-75 us, a ``take_message`` on a subscription handle ~1 us.  At
10 kHz the per-sample topics (encoder, command) are therefore taken *inline*: a
WaitSet over the hot subscriptions, ``take_message``, the handler, in one thread
(:class:`InlineLoop`).  Everything slow (parameters, services, /clock, timers) stays
on an ordinary SingleThreadedExecutor that the loop spins with zero timeout every
``service_period`` seconds of wall time (20 ms), so ``ros2 param set`` and the services keep
working during a run.  The hot subscriptions are ordinary subscriptions with the
same handler as callback: if the executor happens to take a hot message, it is
processed by the same code, once, in order (one thread).  A zero-timeout spin of the
executor costs ~0.3 ms here, hence every 20 ms: parameters and services answer
within that, and the per-sample path loses ~1.5 %.

**rclpy internals relied on** (not public API; tested with ros-jazzy-rclpy 7.1.x from the
PyPI wheels, Jazzy): ``rclpy.impl.implementation_singleton.rclpy_implementation.WaitSet``
(constructor ``(subs, guards, timers, clients, services, events, context_handle)``,
``clear_entities``, ``add_subscription``, ``wait(ns)``), ``Subscription.handle.take_message(
msg_type, raw)`` returning ``(msg, info)`` or None, and ``Subscription.raw``/``msg_type``.
A new rclpy that changes them breaks this module only; ``test/node`` fails at once.

**Message info**: a handler marked :func:`with_message_info` gets ``(raw, info)``, ``info`` being the
subscription's :class:`~fts_control.ros.message_info.InfoTaker` (``info.gid``: the publisher of that
message), for a raw subscription; put such subscriptions in an :class:`InlineOnly` callback group, so
that the executor never takes one of their messages without the info.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Iterable

import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from . import message_info
from .guards import CallbackErrors


def with_message_info(handler: Callable) -> Callable:
    """Mark a hot handler that takes ``(raw, info)``: the loop passes the message info (see the module)."""
    handler.wants_message_info = True
    return handler


class InlineOnly(CallbackGroup):
    """A callback group the executor never waits on nor takes from: its subscriptions are the inline loop's."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class InlineLoop:
    """WaitSet + take_message over the hot subscriptions of one or more nodes, in one thread.

    ``add(sub, handler)``: messages of ``sub`` go to ``handler(msg)``.  ``run_until(done)``
    waits, takes every ready message in subscription order, and every ``service_period``
    seconds spins the executor once with zero timeout (parameters, services, slow timers).
    ``deadline`` hooks (free-running simulator) get called when their time has come.

    An exception out of a handler or out of the executor's callbacks does not end the loop:
    it is counted in ``errors`` (:class:`~fts_control.ros.guards.CallbackErrors`) and logged,
    and the loop goes on (a peer's message must not kill the node).  Only a shutdown ends it.
    """

    def __init__(self, executor: SingleThreadedExecutor, context=None, service_period: float = 0.02,
                 log: Callable[[str], None] | None = None) -> None:
        self.executor = executor
        self.context = context or rclpy.get_default_context()
        self.service_period = service_period
        self._subs: list[tuple[Any, Callable[..., None], Any]] = []
        self._ws = None
        self.tick: Callable[[float], float | None] | None = None   # returns seconds until next deadline
        #: a reader off the critical path (the supervisor) wakes at most this often, taking a batch
        #: each time: fewer wake-ups on a machine with fewer cores than processes
        self.min_period = 0.0
        self.errors = CallbackErrors(log)

    def add(self, sub, handler: Callable[..., None]) -> None:
        """Take ``sub``'s messages inline; a handler marked :func:`with_message_info` also gets their info."""
        info = message_info.taker(sub) if getattr(handler, "wants_message_info", False) else None
        self._subs.append((sub, handler, info))
        self._ws = None

    def _waitset(self):
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.context.handle)
        return self._ws

    def poll(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for hot messages and handle all that are there; returns how many."""
        ws = self._waitset()
        ws.clear_entities()
        for sub, _, _ in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9) if timeout_s > 0 else 0)
        n = 0
        for sub, handler, info in self._subs:
            if info is not None:
                n += self._take_with_info(sub, handler, info)
                continue
            handle, mtype, raw = sub.handle, sub.msg_type, sub.raw
            while True:
                got = handle.take_message(mtype, raw)
                if got is None:
                    break
                try:
                    handler(got[0])
                except Exception as exc:
                    self._caught(sub.topic_name, exc)
                n += 1
        return n

    def _take_with_info(self, sub, handler: Callable[..., None], info) -> int:
        take, n = info.take, 0
        while True:
            raw = take()
            if raw is None:
                return n
            try:
                handler(raw, info)
            except Exception as exc:
                self._caught(sub.topic_name, exc)
            n += 1

    def run_until(self, done: Callable[[], bool], max_wait: float = 0.05) -> None:
        """Run until ``done()`` or the context shuts down (SIGINT): then return quietly."""
        try:
            self._run(done, max_wait)
        except Exception:
            if self.context.ok():
                raise

    def _run(self, done: Callable[[], bool], max_wait: float) -> None:
        last_service = time.monotonic()
        executor = self.executor
        while not done() and self.context.ok():
            wait = max_wait
            if self.tick is not None:
                nxt = self.tick(time.monotonic())
                if nxt is not None:
                    wait = min(wait, max(nxt, 0.0))
            if self.min_period:
                t_woke = time.monotonic()
                self.poll(wait)
                rest = self.min_period - (time.monotonic() - t_woke)
                if rest > 0:
                    time.sleep(rest)
            else:
                self.poll(wait)
            now = time.monotonic()
            if now - last_service >= self.service_period:
                last_service = now
                try:
                    executor.spin_once(timeout_sec=0.0)
                except ExternalShutdownException:
                    raise
                except Exception as exc:
                    self._caught("executor", exc)

    def _caught(self, source: str, exc: Exception) -> None:
        if not self.context.ok():
            raise exc                   # shutting down: the loop ends anyway
        self.errors.record(source, exc)


def wait_for_subscribers(pub_checks: Iterable[tuple[Any, int]], executor, timeout: float = 30.0,
                         done: Callable[[], bool] | None = None) -> bool:
    """Wait until each publisher has at least the given number of matched subscriptions."""
    t_end = time.monotonic() + timeout
    checks = list(pub_checks)
    while time.monotonic() < t_end:
        if all(pub.get_subscription_count() >= n for pub, n in checks):
            return True
        if done is not None and done():
            return False
        executor.spin_once(timeout_sec=0.02)
    return False


def wait_one(sub, context, timeout_s: float) -> None:
    """Block until ``sub`` has a message or ``timeout_s`` passed (a one-entity WaitSet)."""
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
    ws.clear_entities()
    ws.add_subscription(sub.handle)
    ws.wait(int(timeout_s * 1e9))
