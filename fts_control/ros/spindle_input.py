"""The spindle-phase input of a node: theta at each encoder sample's stamp, from the message that covers it.

The simulator publishes the phase message of a stamp just *before* the encoder sample of that
stamp (every ``spindle_divider`` samples).  For sample k the covering message is the newest one
stamped at or before k.  A node cannot know from the encoder alone whether a message stamped k
exists, but the stream tells: once two messages have come, the next one is *due* at
``newest + period``.  So, per encoder sample:

* a message is due at or before the stamp: drain the subscription (it is normally there already:
  it was published first); if it is still missing and ``wait`` > 0 (lockstep), wait for it up to
  ``wait`` seconds -- the ROS run then uses exactly the message the offline emulation does;
* no message is due: the newest one covers the sample (nothing to wait for, no cost);
* free-running (``wait`` = 0): drain only, and extrapolate from the newest message at or before the
  stamp, at most ``max_extrapolation`` old (``age_max_s`` is reported; older: no phase).

A phase message that arrives after a sample it should have covered was decided without it is
counted (``late``): nothing is silently taken from the wrong message.
"""
from __future__ import annotations

import time
from typing import Callable

from ..core.spindle_phase import PhaseTracker
from .inline_loop import wait_one
from .stamps import stamp_ns


class SpindleInput:
    """The spindle phase subscription + history: theta for each encoder sample."""

    def __init__(self, sub, context, max_extrapolation: float, catch_up: float = 0.02, wait: float = 0.0) -> None:
        self.sub, self.context = sub, context
        self.tracker = PhaseTracker()
        self.max_ns = int(max_extrapolation * 1e9)
        self.catch_up = catch_up        # free-running: a message that is newer than nothing yet
        self.wait = wait                # lockstep: longest wait for a due message, s (0: never)
        self.period_ns = 0              # the stream's own period (newest - previous stamp)
        self._due_ns = -1               # stamp at which the next message is due (-1: unknown: drain)
        self._decided_ns = -1           # newest encoder stamp decided
        self._used_ns = -1              # stamp of the message it was decided with
        self.late = 0                   # messages that came after a sample they covered was decided
        self.waited = 0                 # samples that had to wait for their message
        self.timeouts = 0               # due messages that did not come within ``wait``
        self.age_max_ns = 0             # oldest message used (extrapolation age), ns
        #: the owner's take of one message, False when none is left (None: rclpy's take, into on_message)
        self.reader: Callable[[], bool] | None = None

    def on_message(self, msg) -> bool:
        """A phase message (JointState: position[0] theta, velocity[0] omega); True if the tracker took it."""
        if not (len(msg.position) and len(msg.velocity)):
            return False
        return self.on_phase(msg.position[0], msg.velocity[0], stamp_ns(msg.header.stamp))

    def on_phase(self, theta: float, omega: float, t: int) -> bool:
        """theta (rad), omega (rad/s) stamped t (ns); True if the tracker took it as its newest message."""
        tr = self.tracker
        newest = tr.newest_ns
        tr.update(theta, omega, t)    # a copy or an out-of-order message is not taken
        now = tr.newest_ns
        if now == newest:
            return False
        if now < newest:                # the stream started again (a restarted simulator): so does this
            self._decided_ns = self._used_ns = -1
            self.period_ns, self._due_ns = tr.period_ns, -1
            return True
        if self._used_ns < t <= self._decided_ns:
            self.late += 1              # it covered a sample already decided from an older message
        # the tracker's period: a message it did not take (a peer's, off the grid or the angle) changes nothing
        self.period_ns = tr.period_ns
        if newest >= 0 and now == t and self.period_ns > 0:
            self._due_ns = t + self.period_ns
        else:
            self._due_ns = -1           # one message: the period is not known yet, drain every sample
        return True

    def _drain(self) -> None:
        if self.reader is not None:     # the node's own take (the publisher's GID: its source check)
            while self.reader():
                pass
            return
        sub = self.sub
        handle, mtype, raw = sub.handle, sub.msg_type, sub.raw
        while True:
            got = handle.take_message(mtype, raw)
            if got is None:
                return
            self.on_message(got[0])

    def theta_at(self, t_ns: int) -> float | None:
        """theta (rad) at t_ns, or None if no phase message within ``max_extrapolation`` before it."""
        due = self._due_ns
        if due < 0 or t_ns >= due:          # a message is due (or the period is not known yet)
            self._drain()
            if self.wait > 0.0 and (self.tracker.newest_ns < 0 or t_ns >= self._due_ns > 0):
                self._wait_due(t_ns)
        tr = self.tracker
        if not tr.select(t_ns):
            if tr.newest_ns < 0 and self.wait <= 0.0:
                self._catch_up(t_ns)    # free-running start: the first message may be just behind
            if not tr.select(t_ns):
                return None
        used = tr.t_ns
        age = t_ns - used
        if age > self.max_ns:
            return None
        if age > self.age_max_ns:
            self.age_max_ns = age
        if t_ns > self._decided_ns:
            self._decided_ns = t_ns
            self._used_ns = used
        return tr.at(t_ns)

    def _wait_due(self, t_ns: int) -> None:
        """Lockstep: wait (bounded) until the message due at or before t_ns is here."""
        tr = self.tracker
        deadline = time.monotonic() + self.wait
        self.waited += 1
        while tr.newest_ns < 0 or t_ns >= self._due_ns > 0:
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.timeouts += 1
                return
            if tr.newest_ns >= 0 and self.sub.get_publisher_count() == 0:
                # the phase source has left (two axes on one spindle: the other axis's drive ended its
                # run): no message will come, extrapolate at once instead of holding this cell
                self.timeouts += 1
                return
            wait_one(self.sub, self.context, min(left, 0.01))
            self._drain()

    def _catch_up(self, t_ns: int) -> None:
        t_end = time.monotonic() + self.catch_up
        while self.tracker.newest_ns < 0 and time.monotonic() < t_end:
            wait_one(self.sub, self.context, 0.001)
            self._drain()

    @property
    def omega(self) -> float:
        return self.tracker.omega

    @property
    def age_max_s(self) -> float:
        return self.age_max_ns * 1e-9

    def summary(self) -> dict:
        """Key values for /diagnostics."""
        return {"phase_period_ms": f"{self.period_ns * 1e-6:.3f}", "phase_age_max_ms": f"{self.age_max_s * 1e3:.3f}",
                "phase_late": self.late, "phase_waits": self.waited, "phase_wait_timeouts": self.timeouts,
                "phase_rejected_inconsistent": self.tracker.rejected_inconsistent}
