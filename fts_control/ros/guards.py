"""What a peer on the domain sends must not end a node: callback errors counted, lifecycle refusals answered.

* :class:`CallbackErrors`: an exception out of a message or service callback is caught by the
  loop (:mod:`fts_control.ros.inline_loop`), counted per source (topic, or ``executor`` for
  services, parameters and timers) and exception type, logged at most once a second per
  key, and shown on the node's /diagnostics.  It is the net under the nodes' own checks: a
  malformed message that a node validates is rejected there, with its own reason.
* :func:`refuse_invalid_transitions`: rclpy's lifecycle ``change_state`` service raises RCLError
  for a transition the current state does not have (activate before configure, transition id
  99); rclcpp answers ``success: false``.  This answers as rclcpp does.
"""
from __future__ import annotations

import time
from collections import Counter
from typing import Any, Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class CallbackErrors:
    """Counts of exceptions caught in callbacks, by (source, exception type)."""

    def __init__(self, log: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic,
                 log_period: float = 1.0) -> None:
        self.counts: Counter[tuple[str, str]] = Counter()
        self.last = ""
        self._log, self._clock, self._period = log, clock, log_period
        self._logged: dict[tuple[str, str], float] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def record(self, source: str, exc: BaseException) -> None:
        key = (source, type(exc).__name__)
        self.counts[key] += 1
        self.last = f"{source}: {type(exc).__name__}: {str(exc)[:200]}"
        now = self._clock()
        if self._log is not None and now - self._logged.get(key, -1e300) >= self._period:
            self._logged[key] = now
            self._log(f"callback error (counted, node keeps running): {self.last} [{self.counts[key]} so far]")

    def summary(self) -> str:
        return ", ".join(f"{src} {typ} x{n}" for (src, typ), n in sorted(self.counts.items()))


def refuse_invalid_transitions(node: Any) -> None:
    """Make the lifecycle ``change_state`` service answer an invalid transition with ``success: false``."""
    service = getattr(node, "_service_change_state", None)
    if service is None:
        return
    inner = service.callback

    def change_state(req, resp):
        try:
            return inner(req, resp)
        except _rclpy.RCLError as exc:
            node.get_logger().warning(f"lifecycle transition {req.transition.id} '{req.transition.label}' "
                                      f"refused: {str(exc).splitlines()[0]}")
            resp.success = False
            return resp

    service.callback = change_state
