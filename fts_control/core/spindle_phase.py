"""The spindle angle at a sample time, from a lower-rate spindle phase stream.

The simulator (or a CNC) publishes the spindle phase every few samples; the
controller and the supervisor extrapolate from the latest phase message at or before
each encoder sample, to second order: theta = theta_m + omega_m dt + alpha dt^2 / 2,
with alpha the spindle's acceleration from the last two messages.  At constant speed
this is exact to rounding; with a speed ripple of +-5 % at 0.7 Hz and a message every
5 ms the error stays below 1e-6 rad (0.3 nm of tool path).  A short history is kept, so a consumer that lags
behind the sample stream (a supervisor on a busy machine) still uses the phase
message that belongs to each sample, not a newer one.

An angle within 1e-9 revolution of the index counts as past it, the same rule as
the simulated spindle (fts_sim.spindle), so both see the index on the same sample.

Plausibility (:meth:`PhaseTracker.set_plausibility`): a message stamped more than a window
ahead of the newest one, or more than the window behind it, is not taken (one message
stamped +1000 s must not become the phase of every later sample); ``follow`` such messages
in a row that go on consistently from the jump are taken together (the stream really
jumped: a restarted simulator, whose stamps start again at 0, is followed).
"""
from __future__ import annotations

import math
from collections import deque

from .guard import NEVER, JumpFollower

TWO_PI = 2.0 * math.pi
INF = math.inf
REJECTED, ACCEPTED, FOLLOWED = 0, 1, 2


def wrap(theta: float) -> float:
    r = math.floor(theta / TWO_PI + 1e-9)
    theta -= r * TWO_PI
    return theta if theta > 0.0 else 0.0


class PhaseTracker:
    """Phase messages in, theta at any recent sample time out."""

    def __init__(self, history: int = 2000, window_ns: float = INF, follow: int = 0) -> None:
        """``window_ns`` = inf and ``follow`` = 0: any newer message is taken, an older one never."""
        self._hist: deque[tuple[int, float, float, float]] = deque(maxlen=history)
        self.theta = 0.0
        self.omega = 0.0
        self.alpha = 0.0
        self.t_ns = 0
        self.rejected_old = 0           # duplicates and out-of-order messages (within the window behind)
        self.rejected_jump = 0          # implausible: more than the window ahead or behind, not (yet) followed
        self._run: list[tuple[int, float, float]] = []
        self.set_plausibility(window_ns, follow)

    def set_plausibility(self, window_ns: float, follow: int) -> None:
        """Messages more than ``window_ns`` ahead of or behind the newest are taken only as a run of ``follow``."""
        if not window_ns > 0:
            raise ValueError(f"PhaseTracker: window_ns must be > 0, got {window_ns!r}")
        self.window_ns = window_ns
        self.jumps = JumpFollower(window_ns, follow if follow > 0 else NEVER)
        self._run.clear()

    @property
    def followed(self) -> int:
        """Jumps of the stream followed so far."""
        return self.jumps.followed

    @property
    def valid(self) -> bool:
        return bool(self._hist)

    @property
    def newest_ns(self) -> int:
        return self._hist[-1][0] if self._hist else -1

    def update(self, theta: float, omega: float, t_ns: int) -> int:
        """Take one phase message: ACCEPTED, FOLLOWED (a jump the stream went on from) or REJECTED (counted).

        FOLLOWED back (a restart) starts the history afresh with the run; ahead, it appends the run.
        """
        h = self._hist
        if h:
            newest = h[-1][0]
            if newest < t_ns <= newest + self.window_ns:
                if self._run:
                    self._run.clear()
                    self.jumps.forget()
                self._append(theta, omega, t_ns)
                return ACCEPTED
            if newest - self.window_ns <= t_ns <= newest:
                self.rejected_old += 1      # a copy or out of order: the stream stays monotonic
                return REJECTED
            return self._jump(theta, omega, t_ns, newest)
        self._append(theta, omega, t_ns)
        return ACCEPTED

    def _jump(self, theta: float, omega: float, t_ns: int, newest: int) -> int:
        run = self._run
        if run and t_ns == run[-1][0]:
            self.rejected_jump += 1         # a copy of the candidate: the run neither grows nor ends
            return REJECTED
        followed = self.jumps.offer(t_ns)
        if self.jumps.count == 1:
            run.clear()                     # a new candidate run starts here
        run.append((t_ns, theta, omega))
        if not followed:
            self.rejected_jump += 1
            return REJECTED
        if run[0][0] < newest:              # back in time: a new stream, the old history is not its past
            self._hist.clear()
        for t, th, w in run:
            self._append(th, w, t)
        run.clear()
        return FOLLOWED

    def _append(self, theta: float, omega: float, t_ns: int) -> None:
        h = self._hist
        alpha = 0.0
        if h:
            t0, _, w0, _ = h[-1]
            alpha = (omega - w0) / ((t_ns - t0) * 1e-9)
            if not math.isfinite(alpha):
                alpha = 0.0
        h.append((t_ns, theta, omega, alpha))
        if len(h) == 1:
            self.t_ns, self.theta, self.omega, self.alpha = t_ns, theta, omega, alpha

    def select(self, t_ns: int) -> bool:
        """Make the newest message at or before t_ns current; False if there is none."""
        h = self._hist
        while len(h) > 1 and h[1][0] <= t_ns:
            h.popleft()
        if not h or h[0][0] > t_ns:
            return False
        self.t_ns, self.theta, self.omega, self.alpha = h[0]
        return True

    def peek(self, t_ns: int, max_age_ns: float) -> float | None:
        """theta at t_ns from the newest message at or before it (at most ``max_age_ns`` old), else None.

        Changes nothing (:meth:`select` drops older messages): for a sample whose stamp is not
        trusted, which must not move the history the real samples need.
        """
        h = self._hist
        if not h or h[0][0] > t_ns or t_ns - h[-1][0] > max_age_ns and h[-1][0] <= t_ns:
            return None
        for t, theta, omega, alpha in reversed(h):
            if t <= t_ns:
                if t_ns - t > max_age_ns:
                    return None
                dt = (t_ns - t) * 1e-9
                if dt == 0.0 or not (0.0 <= theta < TWO_PI) or not math.isfinite(omega):
                    return theta
                return wrap(theta + (omega + 0.5 * alpha * dt) * dt)
        return None

    def at(self, t_ns: int) -> float:
        """theta at t_ns (rad, [0, 2 pi)) from the current message (call select first)."""
        dt = (t_ns - self.t_ns) * 1e-9
        theta, omega = self.theta, self.omega
        if dt == 0.0 or not (0.0 <= theta < TWO_PI) or not math.isfinite(omega):
            return theta            # a bad phase value is passed on as it is: the receiver's guard rejects it
        return wrap(theta + (omega + 0.5 * self.alpha * dt) * dt)
