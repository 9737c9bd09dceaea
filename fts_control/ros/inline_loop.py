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

#: default of :attr:`InlineLoop.max_take`: 25 ms of a flood at ~10 us a message, far more than one wake-up
#: of the per-sample path takes (one to a few messages; the supervisor's 2 ms batches ~20)
MAX_TAKE = 256
#: :class:`Intake` reads the clock once per this many messages
RATE_BATCH = 512


class Intake:
    """What the inline loop took from one subscription: messages, malformed ones, wake-ups at the cap, peak rate.

    ``peak_rate`` is the most messages per second over windows of at least a second and
    :data:`RATE_BATCH` messages (wall clock; the clock is read once a batch): a peer flooding a topic
    shows here, whatever the node then does with the messages.
    """

    __slots__ = ("topic", "taken", "malformed", "capped", "peak_rate", "_t0", "_n")

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.taken = 0
        self.malformed = 0
        self.capped = 0
        self.peak_rate = 0.0
        self._t0 = time.monotonic()
        self._n = 0

    def note(self, n: int, capped: bool) -> None:
        self.taken += n
        self._n += n
        if capped:
            self.capped += 1
        if self._n < RATE_BATCH:
            return
        now = time.monotonic()
        dt = now - self._t0
        if dt >= 1.0:
            rate = self._n / dt
            if rate > self.peak_rate:
                self.peak_rate = rate
            self._t0, self._n = now, 0

    def values(self) -> dict:
        t = self.topic
        return {f"intake.{t}.peak_rate": f"{self.peak_rate:.0f}", f"intake.{t}.malformed": self.malformed,
                f"intake.{t}.capped": self.capped}


def intake(sub) -> Intake:
    """The one :class:`Intake` of ``sub`` (kept on the subscription, as its message-info taker is)."""
    it = getattr(sub, "_fts_intake", None)
    if it is None:
        it = Intake(sub.topic_name.rsplit("/", 1)[-1])
        sub._fts_intake = it
    return it


def intake_values(*subs) -> dict:
    """Key values for /diagnostics: the intake of each subscription that the loop has taken from."""
    out: dict = {}
    for sub in subs:
        it = getattr(sub, "_fts_intake", None)
        if it is not None:
            out.update(it.values())
    return out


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
        self._subs: list[tuple[Any, Callable[..., None], Any, Intake]] = []
        self._ws = None
        self.tick: Callable[[float], float | None] | None = None   # returns seconds until next deadline
        #: a reader off the critical path (the supervisor) wakes at most this often, taking a batch
        #: each time: fewer wake-ups on a machine with fewer cores than processes
        self.min_period = 0.0
        #: most messages taken from one subscription per wake-up (the others and the executor come first)
        self.max_take = MAX_TAKE
        self.errors = CallbackErrors(log)

    def add(self, sub, handler: Callable[..., None]) -> None:
        """Take ``sub``'s messages inline; a handler marked :func:`with_message_info` also gets their info."""
        info = message_info.taker(sub) if getattr(handler, "wants_message_info", False) else None
        self._subs.append((sub, handler, info, intake(sub)))
        self._ws = None

    def replace(self, sub, handler: Callable[..., None]) -> None:
        """Give ``sub``'s messages to ``handler`` from now on (its place, message-info taker and intake kept)."""
        for i, (s, _old, info, stats) in enumerate(self._subs):
            if s is sub:
                self._subs[i] = (s, handler, info, stats)
                return
        raise KeyError(f"{sub.topic_name} is not taken by this loop")

    def _waitset(self):
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.context.handle)
        return self._ws

    def poll(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for hot messages and handle those that are there; returns how many.

        At most ``max_take`` messages per subscription per wake-up: a flooded subscription waits for the
        next wake-up (at once: it is still ready) instead of starving the others and the executor.  A
        message that cannot be taken (bytes that do not deserialize) is counted, never raised.
        """
        ws = self._waitset()
        ws.clear_entities()
        for entry in self._subs:
            ws.add_subscription(entry[0].handle)
        ws.wait(int(timeout_s * 1e9) if timeout_s > 0 else 0)
        n, cap = 0, self.max_take
        for sub, handler, info, stats in self._subs:
            if info is not None:
                k = self._take_with_info(sub, handler, info, cap)
            else:
                k = self._take(sub, handler, cap, stats)
            if k:
                n += k
                stats.note(k, k >= cap)
        return n

    def _take(self, sub, handler: Callable[..., None], cap: int, stats: Intake) -> int:
        handle, mtype, raw = sub.handle, sub.msg_type, sub.raw
        n = 0
        while n < cap:
            try:
                got = handle.take_message(mtype, raw)
            except Exception as exc:         # bytes that do not deserialize (a peer's malformed message)
                n += 1
                stats.malformed += 1
                self._caught(sub.topic_name, exc)
                continue
            if got is None:
                break
            n += 1
            try:
                handler(got[0])
            except Exception as exc:
                self._caught(sub.topic_name, exc)
        return n

    def _take_with_info(self, sub, handler: Callable[..., None], info, cap: int) -> int:
        take, n = info.take, 0
        while n < cap:
            raw = take()
            if raw is None:
                break
            n += 1
            try:
                handler(raw, info)
            except Exception as exc:
                self._caught(sub.topic_name, exc)
        return n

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


#: the variable Fast DDS 2.x (rmw_fastrtps, Jazzy) reads its XML profiles from when a participant is created
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_cell_dds_profile(env: dict | None = None) -> str | None:
    """Point Fast DDS at ``config/fastdds.xml`` unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` is already set.

    Call before ``rclpy.init``.  The profile shortens the reliable writers' heartbeat period (3 s -> 20 ms):
    the time a reader that lost a sample, or that matched after the writer's first GAP (a restarted
    controller), waits for it.  Returns the file in effect (None: none found).  See the file's comment.
    """
    import os
    env = os.environ if env is None else env
    if env.get(DDS_PROFILE_VARIABLE):
        return env[DDS_PROFILE_VARIABLE]
    from ..core import params as P
    try:
        path = P.config_dir() / "fastdds.xml"
    except P.ParameterError:
        return None
    if not path.is_file():
        return None
    env[DDS_PROFILE_VARIABLE] = str(path)
    return str(path)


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
