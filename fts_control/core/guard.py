"""The input guard: a sample is validated before it reaches the controller.

A NaN from a dropped message, a glitching encoder or an impossible spindle speed
must not reach eq. (4)'s state estimate, the laws or the learned signal (an
integrator over many revolutions keeps a bad sample for the rest of the part).
Plain floats: one chained comparison per value on the accepted path.

Stamps are checked against the stream they belong to, not only against the last one: a
sample more than a window ahead of the stream is implausible (one message stamped +1000 s
must not become "now"), and one behind it is old.  Neither is followed until the stream
goes on consistently from it (:class:`JumpFollower`): a simulator that really restarted
(stamps back to 0, then on, sample by sample) is followed after ``follow`` samples.
:class:`SourceFilter` keeps the samples of one publisher (the cell's drive) only.
"""
from __future__ import annotations

import math
import time
from numbers import Integral
from typing import Any, Callable, Hashable, Iterable

from .config import SafetyLimits

TWO_PI = 2.0 * math.pi
INF = math.inf
NEVER = 1 << 62                 # a run length no stream reaches: "never follow"


class JumpFollower:
    """Follows a stream that jumped only once it goes on consistently from the jump.

    ``offer(t)`` takes a stamp the stream does not expect (too far ahead or behind): it is the
    newest of a candidate run when it is 0 < t - previous <= ``window`` after the previous offer,
    else it starts a new run (a copy of the previous offer changes nothing).  ``offer`` is True
    for the ``follow``-th stamp of a run: the caller then follows the stream from it.  Any
    stamp the stream did expect ends the run (:meth:`forget`).  Stamps of any numeric unit.
    """

    __slots__ = ("window", "follow", "followed", "_last", "_count")

    def __init__(self, window: float, follow: int) -> None:
        if not (window > 0 and int(follow) >= 1):
            raise ValueError(f"JumpFollower: need window > 0 and follow >= 1, got {window!r}, {follow!r}")
        self.window = window
        self.follow = int(follow)
        self.followed = 0           # jumps followed so far
        self.forget()

    def forget(self) -> None:
        """Drop the candidate run (the stream went on as expected)."""
        self._last: Any = None
        self._count = 0

    @property
    def count(self) -> int:
        """Stamps in the current candidate run."""
        return self._count

    def offer(self, t: Any) -> bool:
        """True when ``t`` completes a run of ``follow`` consistent stamps (the run is then over)."""
        last = self._last
        if last is not None and t == last:
            return False
        if last is not None and 0 < t - last <= self.window:
            self._count += 1
        else:
            self._count = 1
        self._last = t
        if self._count >= self.follow:
            self.forget()
            self.followed += 1
            return True
        return False


class StampFilter:
    """One stream's stamps: strictly newer and at most ``window`` ahead, else rejected by reason until followed.

    ``check(t)`` returns ACCEPTED, FOLLOWED (a jump the stream went on from: the caller's own
    notion of the stream, e.g. a sample counter, restarts there) or REJECTED; rejections are
    counted in ``counts`` under ``stamp_duplicate``, ``stamp_backwards`` or ``stamp_ahead``.
    """

    REJECTED, ACCEPTED, FOLLOWED = 0, 1, 2
    REASONS = ("stamp_duplicate", "stamp_backwards", "stamp_ahead")

    __slots__ = ("newest", "window", "jumps", "counts")

    def __init__(self, window: float, follow: int) -> None:
        self.window = window
        self.jumps = JumpFollower(window, follow)
        self.counts: dict[str, int] = dict.fromkeys(self.REASONS, 0)
        self.newest: Any = None

    def check(self, t: Any) -> int:
        newest = self.newest
        if newest is None or newest < t <= newest + self.window:
            self.newest = t
            self.jumps.forget()
            return self.ACCEPTED
        if t == newest:
            self.counts["stamp_duplicate"] += 1
            return self.REJECTED
        if self.jumps.offer(t):
            self.newest = t
            return self.FOLLOWED
        self.counts["stamp_backwards" if t < newest else "stamp_ahead"] += 1
        return self.REJECTED

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())


class SourceFilter:
    """Samples from the cell's drive only: publisher ids (a DDS GID as an int) learned or looked up.

    * ``learn``: the publisher of the first sample the caller accepts (:meth:`learn`) is the
      drive; until then every sample passes.  A sample of another publisher is refused, unless
      the learned one is no longer among the topic's publishers (``lookup()``, at most once per
      ``period`` s): the drive was restarted, and the next accepted sample's publisher is learned;
    * ``node``: ``lookup()`` returns the ids of the drive node's own publishers on the topic (the
      node knows its drive by name); an unknown id refreshes that set, at most once per ``period``
      (every 50 ms while it is empty: the graph names a new node a little after its data flows).

    ``lookup`` is the caller's (the ROS graph); a refusal is counted in ``rejected``.
    """

    MODES = ("learn", "node")

    __slots__ = ("mode", "allowed", "pending", "rejected", "relearned", "lookups", "_lookup", "_clock",
                 "period", "_last_lookup")

    def __init__(self, mode: str, lookup: Callable[[], Iterable[Hashable]], period: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if mode not in self.MODES:
            raise ValueError(f"SourceFilter: mode {mode!r} is not one of {', '.join(self.MODES)}")
        self.mode = mode
        self.allowed: set[Hashable] = set()
        self.pending = mode == "learn"      # learning and nothing learned yet: every sample passes
        self.rejected = 0
        self.relearned = 0
        self.lookups = 0
        self._lookup, self._clock, self.period = lookup, clock, float(period)
        self._last_lookup = -INF

    def allows(self, src: Hashable) -> bool:
        """May a sample of publisher ``src`` reach the guard?"""
        if src in self.allowed or self.pending:
            return True
        now = self._clock()
        # nothing known yet (node mode before the graph names the drive): look again sooner
        if now - self._last_lookup >= (self.period if self.allowed else min(self.period, 0.05)):
            self._last_lookup = now
            self.lookups += 1
            present = set(self._lookup())
            if self.mode == "node":
                self.allowed = present
                if src in present:
                    return True
            elif not self.allowed & present:          # the learned drive left the graph: learn anew
                self.allowed.clear()
                self.pending = True
                self.relearned += 1
                return True
        self.rejected += 1
        return False

    def learn(self, src: Hashable) -> None:
        """The caller accepted a sample of ``src``: it is the drive (``learn`` mode, nothing learned yet)."""
        if self.pending:
            self.allowed = {src}
            self.pending = False

    @property
    def known(self) -> tuple[Hashable, ...]:
        return tuple(self.allowed)


def _window_ns(window_s: float) -> int | float:
    """A stamp window in s as ns (inf: none)."""
    return round(window_s * 1e9) if math.isfinite(window_s) else INF


class InputGuard:
    """Validates one sample: y (m), theta (rad, [0, 2 pi)), omega (rad/s, [0, omega_max]), stamp (int ns).

    A rejected sample is counted under the first reason that applies (so the
    counts add up to ``rejected``) and does not advance the last stamp: only
    accepted samples define "newer".  A stamp more than ``stamp_window_s`` ahead of
    the stream is ``stamp_ahead``, one older than the last accepted ``stamp_backwards``
    (the stream: the newest stamp within the window, of an accepted sample or of one
    rejected for its values, so that the good sample after a burst of bad ones is on it); a run
    of ``follow`` otherwise valid samples that goes on consistently from such a jump
    is followed (its last sample accepted: a restarted stream, or samples really lost
    upstream, which the watchdog then judges).  Stamps are Python ints (sec * 10**9 +
    nanosec of a ROS time); other integer types (numpy) take a slower path.
    """

    REASONS = ("y_nan", "y_inf", "y_range", "stamp_invalid", "stamp_duplicate", "stamp_backwards", "stamp_ahead",
               "theta_nan", "theta_inf", "theta_range", "omega_nan", "omega_inf", "omega_negative", "omega_range")

    __slots__ = ("y_max", "omega_max", "last_stamp", "accepted", "rejected", "counts", "last_reason",
                 "window_ns", "jumps", "_ahead")

    def __init__(self, y_max: float, omega_max: float, stamp_window_s: float = INF, follow: int = 0) -> None:
        """``stamp_window_s`` = inf: any newer stamp is accepted; ``follow`` = 0: a jump back is never followed."""
        if not (y_max > 0.0 and omega_max >= 0.0 and stamp_window_s > 0.0):
            raise ValueError(f"InputGuard: need y_max > 0, omega_max >= 0 and stamp_window_s > 0, got {y_max}, "
                             f"{omega_max}, {stamp_window_s}")
        self.y_max = float(y_max)
        self.omega_max = float(omega_max)
        self.window_ns: int | float = _window_ns(stamp_window_s)
        self.jumps = JumpFollower(self.window_ns, follow if follow > 0 else NEVER)
        self.counts: dict[str, int] = dict.fromkeys(self.REASONS, 0)
        self.reset()

    @classmethod
    def from_limits(cls, limits: SafetyLimits) -> InputGuard:
        """``safety.y_max``, ``safety.omega_max``, ``safety.stamp_window`` and ``safety.stamp_follow``."""
        return cls(limits.y_max, limits.omega_max, limits.stamp_window, limits.stamp_follow)

    def reset(self) -> None:
        """Forget the last stamp and the counts."""
        self.restart()
        self.accepted = 0
        self.rejected = 0
        for k in self.counts:
            self.counts[k] = 0
        self.last_reason = ""

    def set_window(self, stamp_window_s: float) -> None:
        """``stamp_window_s`` from now on: the next stamp is accepted up to this far past the stream's."""
        if not stamp_window_s > 0.0:
            raise ValueError(f"InputGuard: need stamp_window_s > 0, got {stamp_window_s!r}")
        self.window_ns = _window_ns(stamp_window_s)
        self.jumps.window = self.window_ns
        if self.last_stamp > -INF:
            self._ahead = self.last_stamp + self.window_ns

    def restart(self) -> None:
        """Forget the last stamp only: a new stream (a restarted simulator's clock starts again at 0)."""
        self.last_stamp: int | float = -INF
        self._ahead: int | float = INF      # newest stamp accepted next: last + window
        self.jumps.forget()

    def plausible(self, stamp_ns: Any) -> bool:
        """Would this stamp be on the stream (newer than the last accepted, within the window)?  Values aside."""
        return self.last_stamp < stamp_ns <= self._ahead

    def check(self, y: float, theta: float, omega: float, stamp_ns: int) -> bool:
        """True if the sample may reach the controller.  NaN fails every comparison: one test each."""
        ym = self.y_max
        if (-ym <= y <= ym and 0.0 <= theta < TWO_PI and 0.0 <= omega <= self.omega_max
                and type(stamp_ns) is int and self.last_stamp < stamp_ns <= self._ahead):
            self.last_stamp = stamp_ns
            self._ahead = stamp_ns + self.window_ns
            self.accepted += 1
            if self.jumps._count:
                self.jumps.forget()
            return True
        if isinstance(stamp_ns, Integral) and type(stamp_ns) is not int and not isinstance(stamp_ns, bool):
            return self.check(y, theta, omega, int(stamp_ns))
        r = self._reason(y, theta, omega, stamp_ns)
        if type(stamp_ns) is int and self.last_stamp < stamp_ns <= self._ahead:
            # on the stream, bad in value: the stream still moved on (a burst of NaN is not a gap)
            if stamp_ns + self.window_ns > self._ahead:
                self._ahead = stamp_ns + self.window_ns
            self.jumps.forget()
        elif r in ("stamp_backwards", "stamp_ahead") and not self._phase_reason(theta, omega) \
                and self.jumps.offer(stamp_ns):
            self.last_stamp = stamp_ns      # the stream went on from the jump: follow it
            self._ahead = stamp_ns + self.window_ns
            self.accepted += 1
            return True
        self.counts[r] += 1
        self.rejected += 1
        self.last_reason = r
        return False

    def _reason(self, y: float, theta: float, omega: float, stamp_ns: Any) -> str:
        # the sample's own content first (y, stamp), then what came from other messages (theta, omega):
        # a sample stamped far off has no phase either, and is counted for its stamp
        ym = self.y_max
        if y != y:
            return "y_nan"
        if y == INF or y == -INF:
            return "y_inf"
        if not -ym <= y <= ym:
            return "y_range"
        if type(stamp_ns) is not int:       # float, bool, None...: not a stamp
            return "stamp_invalid"
        if stamp_ns == self.last_stamp:
            return "stamp_duplicate"
        if stamp_ns < self.last_stamp:
            return "stamp_backwards"
        if stamp_ns > self._ahead:
            return "stamp_ahead"
        return self._phase_reason(theta, omega)

    def _phase_reason(self, theta: float, omega: float) -> str:
        if theta != theta:
            return "theta_nan"
        if theta == INF or theta == -INF:
            return "theta_inf"
        if not 0.0 <= theta < TWO_PI:
            return "theta_range"
        if omega != omega:
            return "omega_nan"
        if omega == INF or omega == -INF:
            return "omega_inf"
        if omega < 0.0:
            return "omega_negative"
        if not omega <= self.omega_max:
            return "omega_range"
        return ""
