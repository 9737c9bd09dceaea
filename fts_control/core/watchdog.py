"""The watchdog: samples that stop coming, jump, or come from a stopped spindle latch a fault.

No clock of its own: every time is passed in (``now_s``, seconds of a monotonic or
simulated clock; stamps in integer nanoseconds), so the same code runs against sim
time, in tests and behind the node.
"""
from __future__ import annotations

import math

from .config import SafetyLimits
from .guard import NEVER, JumpFollower

INF = math.inf
WAITING, OK, FAULT = "WAITING", "OK", "FAULT"


class Watchdog:
    """Stale or missing samples and a stopped spindle; a fault latches until :meth:`reset`.

    * stale: more than ``timeout_s`` of ``now_s`` since the last *valid* sample
      (so a stream of rejected samples is as good as none); checked on every
      sample and on :meth:`check`;
    * missing: a gap of more than ``timeout_s`` between the stamps of two valid
      samples (samples lost upstream, even if the survivors arrive on time);
    * clock backwards: ``now_s`` more than ``timeout_s`` before the last valid
      sample's (sim time restarted): the stale check could never fire again;
    * spindle stopped: omega < ``stop_omega`` for more than ``stop_time_s``.
      Armed only once the spindle has run above the threshold since start-up or
      the last reset: a spindle that has not started yet has not stopped.

    ``timeout_s = inf`` or ``stop_time_s = inf`` disables that check.  Before the
    first valid sample the state is WAITING (no fault: the controller may start
    before the encoder).  A tolerance of 1 ns + 1 ppm absorbs the rounding of
    float clocks (k * 1e-4 s minus (k - 2) * 1e-4 s is not exactly 2e-4 s).

    ``now_window_s`` (finite when "now" is a sample's own stamp, ``safety.time_base``
    stamp): a ``now_s`` given to :meth:`check` -- the stamp of a *rejected* sample --
    counts only when it is within the window of the newest time trusted so far (the last
    valid sample's, or a rejected one's that was), or when ``follow`` such times in a row
    go on consistently from a jump (the stream really moved: a long run of bad samples
    after a real gap is still stale).  A single sample stamped +-1 s then is no "now"
    (counted in ``untrusted``); times of valid samples (:meth:`sample`) are always trusted.
    """

    __slots__ = ("timeout_s", "stop_omega", "stop_time_s", "state", "faulted", "reason", "trips",
                 "_timeout_ns", "_timeout_cmp", "_stop_cmp", "_armed", "_spun", "_slow_since",
                 "_last_stamp", "_last_now", "fault_time", "now_window_s", "jumps", "untrusted", "_ref_now")

    def __init__(self, timeout_s: float, stop_omega: float, stop_time_s: float, now_window_s: float = INF,
                 follow: int = 0) -> None:
        if not (timeout_s > 0.0 and stop_time_s >= 0.0 and stop_omega >= 0.0 and now_window_s > 0.0):
            raise ValueError("Watchdog: need timeout_s > 0, stop_time_s >= 0, stop_omega >= 0, now_window_s > 0")
        self.timeout_s = float(timeout_s)
        self.stop_omega = float(stop_omega)
        self.stop_time_s = float(stop_time_s)
        self._timeout_ns = round(timeout_s * 1e9) if math.isfinite(timeout_s) else INF
        self._timeout_cmp = timeout_s * (1.0 + 1e-6) + 1e-9
        self._stop_cmp = stop_time_s * (1.0 + 1e-6) + 1e-9
        self.now_window_s = float(now_window_s)
        self.jumps = JumpFollower(self.now_window_s, follow if follow > 0 else NEVER)
        self.untrusted = 0              # times of rejected samples not taken as "now"
        self.trips = 0
        self.reset()

    @classmethod
    def from_limits(cls, limits: SafetyLimits) -> Watchdog:
        """``safety.watchdog_timeout``, ``safety.spindle_stop_omega``, ``safety.spindle_stop_time``; with
        ``safety.time_base`` stamp also ``safety.stamp_window`` and ``safety.stamp_follow`` (see the class)."""
        window = limits.stamp_window if limits.time_base == "stamp" else INF
        return cls(limits.watchdog_timeout, limits.spindle_stop_omega, limits.spindle_stop_time, window,
                   limits.stamp_follow)

    def reset(self) -> None:
        """Clear the latch; back to WAITING as at start-up (stale and stop checks re-arm)."""
        self.state = WAITING
        self.faulted = False
        self.reason = ""
        self.fault_time = math.nan
        self._armed = False
        self._spun = False
        self._slow_since: float | None = None
        self._last_stamp = 0
        self._last_now = -INF
        self._ref_now = -INF
        self.jumps.forget()

    def trip(self, reason: str, now_s: float = math.nan) -> bool:
        """Latch a fault (the first reason is kept: the cause, not its consequences).  Returns False."""
        if not self.faulted:
            self.faulted = True
            self.state = FAULT
            self.reason = reason
            self.fault_time = now_s
            self.trips += 1
        return False

    def sample(self, stamp_ns: int, now_s: float, omega: float) -> bool:
        """A valid sample arrived; False if the watchdog is (now) faulted."""
        if self.faulted:
            return False
        if self._armed:
            gap = stamp_ns - self._last_stamp
            if gap > self._timeout_ns:
                return self.trip(f"missing samples: stamp gap {gap * 1e-9:.6g} s > timeout {self.timeout_s:.6g} s",
                                 now_s)
            age = now_s - self._last_now
            if age > self._timeout_cmp:
                return self.trip(f"stale: no valid sample for {age:.6g} s (timeout {self.timeout_s:.6g} s)", now_s)
            if age < -self._timeout_cmp:
                return self._backwards(age, now_s)
        else:
            self._armed = True
            self.state = OK
        if omega < self.stop_omega:
            if self._spun:
                since = self._slow_since
                if since is None:
                    self._slow_since = now_s
                elif now_s - since > self._stop_cmp:
                    return self.trip(f"spindle stopped: omega {omega:.6g} rad/s < {self.stop_omega:.6g} rad/s "
                                     f"for {now_s - since:.6g} s", now_s)
        else:
            self._spun = True
            self._slow_since = None
        self._last_stamp = stamp_ns
        self._last_now = self._ref_now = now_s
        self.jumps.forget()                 # a valid sample: the stream is where it says
        return True

    def check(self, now_s: float) -> bool:
        """No valid sample now: is the last one too old?  False if faulted.

        ``now_s`` outside the trusted window (see the class) is not taken as the time: no verdict.
        """
        if self.faulted:
            return False
        if self._armed:
            if not self._trusted(now_s):
                self.untrusted += 1
                return True
            age = now_s - self._last_now
            if age > self._timeout_cmp:
                return self.trip(f"stale: no valid sample for {age:.6g} s (timeout {self.timeout_s:.6g} s)", now_s)
            if age < -self._timeout_cmp:
                return self._backwards(age, now_s)
        return True

    def _trusted(self, now_s: float) -> bool:
        window = self.now_window_s
        if window == INF:                   # the node's own clock (time base wall): always the time
            return True
        ref = self._ref_now
        if ref - window <= now_s <= ref + window:
            if now_s > ref:
                self._ref_now = now_s
            self.jumps.forget()
            return True
        if self.jumps.offer(now_s):         # a run of consistent times: the clock really moved
            self._ref_now = now_s
            return True
        return False

    def _backwards(self, age: float, now_s: float) -> bool:
        return self.trip(f"clock went backwards by {-age:.6g} s (restarted time source?)", now_s)
