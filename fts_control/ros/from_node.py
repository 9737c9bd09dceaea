"""A control topic taken only from the publishers of one named node (the controller's supervisor).

``iteration_boundary`` and ``active_tool_path`` steer the controller: the second one switches the
tool path it tracks.  Any peer on the domain could publish them; the fuzz campaign did, and one
``active_tool_path`` message of ``{}`` made the controller track another path than the supervisor
measured (28 um rms, for ten revolutions, every status OK).  So the controller takes them from
its supervisor only (``safety.supervisor_node``, unless ``safety.source_check`` is off).

How it knows: the publisher GID of each message (:class:`~fts_control.ros.message_info.InfoTaker`)
against the GIDs that the ROS graph lists for that node's publishers on the topic
(``get_publishers_info_by_topic``).  The graph names a new node a little after its data flows, and a
latched message comes once: so a message of a GID the graph does not list yet is *held* (at most
:data:`HOLD_MAX`, for at most :data:`HOLD_S`) and delivered, in order, as soon as the graph says it
is the supervisor's; one of another node's publishers is dropped at once.  An endpoint the graph lists with an
unknown node (``_NODE_NAME_UNKNOWN_``: its node info has not come yet) counts as not listed: a CI run rejected
the supervisor's own latched announcement that way, when the GID was classified as "another node" for good.
Every drop is counted (``rejected``, ``expired``, ``overflow``).

The subscription is raw and in an :class:`~fts_control.ros.inline_loop.InlineOnly` group, so the
executor never takes it: :meth:`FromNode.drain` does, from a timer every ``period`` and from the
owner's own waits (the lockstep boundary wait).
"""
from __future__ import annotations

import time
from collections import deque
from typing import Any, Callable

from .inline_loop import InlineOnly
from .message_info import gid_key, node_fqn, taker

#: messages of not yet attributed publishers held at most (more: the oldest dropped, counted)
HOLD_MAX = 32
#: a held message whose publisher the graph still does not name after this long is dropped, s
HOLD_S = 5.0
#: the graph is looked up at most this often while something waits for it, s
LOOKUP_PERIOD = 0.05


def _never(_msg: Any) -> None:        # (the executor never takes an InlineOnly subscription)
    pass


class FromNode:
    """``handler(msg)`` for each message of ``topic`` published by the node ``source`` (None: any)."""

    def __init__(self, node: Any, msg_type: Any, topic: str, qos: Any, handler: Callable[[Any], None],
                 period: float = 0.02, clock: Callable[[], float] = time.monotonic,
                 on_error: Callable[[str, Exception], None] | None = None,
                 ready: Callable[[], bool] | None = None) -> None:
        self.node, self.msg_type, self.handler, self.on_error = node, msg_type, handler, on_error
        #: nothing is taken while the owner is not ready (a controller not configured yet): a latched message
        #: that came first waits in the subscription's queue instead of being taken and dropped
        self.ready = ready
        self.sub = node.create_subscription(msg_type, topic, _never, qos, raw=True, callback_group=InlineOnly())
        self.taker = taker(self.sub)
        self.source: str | None = None
        self.allowed: set[int] = set()
        self.others: set[int] = set()
        self.held: deque[tuple[float, int, bytes]] = deque()
        self.rejected = self.expired = self.overflow = self.delivered = 0
        self.errors = 0
        self._clock = clock
        self._looked = -1e300
        self.timer = node.create_timer(period, self.drain)

    def set_source(self, source: str | None) -> None:
        """Take messages from the node ``source`` (fully qualified name) only; None: from any publisher."""
        if source != self.source:
            self.source = source
            self.allowed.clear()
            self.others.clear()
            self._looked = -1e300

    @property
    def checked(self) -> bool:
        return self.source is not None and self.taker.available

    def drain(self) -> int:
        """Take every message there is; deliver those of the source (and held ones it now names). Returns
        how many were delivered."""
        n = 0
        if self.ready is not None and not self.ready():
            return 0
        if self.held:
            n += self._release()
        take = self.taker.take
        while True:
            raw = take()
            if raw is None:
                return n
            gid = self.taker.gid
            if not self.checked or gid is None or gid in self.allowed:
                n += self._deliver(raw)
                continue
            verdict = self._attribute(gid)
            if verdict is True:
                n += self._deliver(raw)
            elif verdict is False:
                self.rejected += 1
            else:
                if len(self.held) >= HOLD_MAX:
                    self.held.popleft()
                    self.overflow += 1
                self.held.append((self._clock(), gid, raw))

    def _attribute(self, gid: int, look: bool = True) -> bool | None:
        """True: the source's publisher; False: another node's; None: the graph does not list it (yet)."""
        if gid in self.allowed:
            return True
        if gid in self.others:
            return False
        now = self._clock()
        if look and now - self._looked >= LOOKUP_PERIOD:
            self._looked = now
            try:
                infos = self.node.get_publishers_info_by_topic(self.sub.topic_name)
            except Exception:           # (a graph query during shutdown)
                infos = []
            for i in infos:
                name = node_fqn(i)
                if name is None:        # (not named yet: the message is held, and the graph asked again)
                    continue
                (self.allowed if name == self.source else self.others).add(gid_key(i.endpoint_gid))
            self.others -= self.allowed
            if gid in self.allowed:
                return True
            if gid in self.others:
                return False
        return None

    def _release(self) -> int:
        n = 0
        now = self._clock()
        keep: deque = deque()
        looked = False
        for t, gid, raw in self.held:
            verdict = self._attribute(gid, look=not looked)
            looked = True
            if verdict is True:
                n += self._deliver(raw)
            elif verdict is False:
                self.rejected += 1
            elif now - t > HOLD_S:
                self.expired += 1
            else:
                keep.append((t, gid, raw))
        self.held = keep
        return n

    def _deliver(self, raw: bytes) -> int:
        from rclpy.serialization import deserialize_message
        try:
            msg = deserialize_message(raw, self.msg_type)
        except Exception:               # bytes that do not deserialize: counted, never raised
            self.errors += 1
            return 0
        self.delivered += 1
        try:
            self.handler(msg)
        except Exception as exc:        # the handler's error: the owner counts it, the drain goes on
            if self.on_error is None:
                raise
            self.on_error(self.sub.topic_name, exc)
        return 1

    def values(self, key: str) -> dict:
        """Counts for /diagnostics under ``key`` (only those that are not zero, and the source)."""
        out: dict = {f"{key}.taken": self.delivered}
        for name in ("rejected", "expired", "overflow", "errors"):
            v = getattr(self, name)
            if v:
                out[f"{key}.{name}"] = v
        if self.held:
            out[f"{key}.held"] = len(self.held)
        return out
