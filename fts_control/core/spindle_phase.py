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

Consistency (``tolerance`` given, issue 10): within the window, a message must also fit the stream
it joins.  Its stamp must lie on the stream's grid (newest + a whole number of the stream's period,
once two intervals in a row have confirmed it: a lost message is fine, one 10 samples ahead is
not; before that the first interval stands in, and a message lost at the start cannot fix a period
twice too long), and its angle must be where the tracked
speed puts it: theta_m within ``tolerance`` of theta_n + omega dt for an omega between the newest
message's and its own (a speed step between two messages, as a CNC's, lies in that band; a band
wider than a quarter turn is no spindle's).  Else it is not taken (``rejected_inconsistent``): one
peer's message neither moves the phase nor the period (``period_ns``: the first interval until two
equal intervals in a row confirm one, then only a followed jump changes it), so a receiver never waits
for a message the fake made "due".
"""
from __future__ import annotations

import math
from collections import deque

from .guard import NEVER, JumpFollower

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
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
        self.rejected_inconsistent = 0  # within the window, but off the stream's grid or its angle (tolerance)
        self.period_ns = 0              # the stream's period (0: not known yet)
        self.period_confirmed = False   # two equal intervals in a row gave it (then the grid is checked)
        self._last_interval = 0
        self._run: list[tuple[int, float, float]] = []
        self.set_plausibility(window_ns, follow)

    def set_plausibility(self, window_ns: float, follow: int, tolerance: float = INF) -> None:
        """Messages more than ``window_ns`` ahead of or behind the newest are taken only as a run of ``follow``;
        with a finite ``tolerance`` (rad) one within the window must fit the stream's grid and angle too."""
        if not window_ns > 0:
            raise ValueError(f"PhaseTracker: window_ns must be > 0, got {window_ns!r}")
        if not tolerance > 0:
            raise ValueError(f"PhaseTracker: tolerance must be > 0, got {tolerance!r}")
        self.tolerance = tolerance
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
                if self.tolerance < INF and not self._consistent(theta, omega, t_ns):
                    self.rejected_inconsistent += 1
                    return REJECTED
                if self._run:
                    self._run.clear()
                    self.jumps.forget()
                self._note_interval(t_ns - newest)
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
        # the followed stream's own period (a restarted drive may publish at another rate), to be confirmed
        self.period_ns = self._last_interval = run[-1][0] - run[-2][0] if len(run) > 1 else 0
        self.period_confirmed = False
        run.clear()
        return FOLLOWED

    def _note_interval(self, iv: int) -> None:
        """The interval before a message taken: the period until confirmed; confirmed by two equal in a row."""
        if self.tolerance == INF:           # no consistency check: every interval is the period (as before)
            self.period_ns = iv
        elif not self.period_confirmed:
            if iv == self._last_interval:
                self.period_ns, self.period_confirmed = iv, True
            elif not self.period_ns:
                self.period_ns = iv
        self._last_interval = iv

    def _consistent(self, theta: float, omega: float, t_ns: int) -> bool:
        """On the stream's grid, and the angle where a speed between the newest message's and this one's puts it."""
        t0, th0, w0, _ = self._hist[-1]
        p = self.period_ns
        if self.period_confirmed and (t_ns - t0) % p:
            return False                    # off the grid: not the drive's stamp
        if not (math.isfinite(theta) and math.isfinite(omega) and math.isfinite(th0) and math.isfinite(w0)):
            return True                     # a bad value is passed on: the receiver's guard rejects it
        dt = (t_ns - t0) * 1e-9
        lo, hi = min(w0, omega) * dt, max(w0, omega) * dt
        if hi - lo > HALF_PI:
            return False
        d = (theta - th0 - 0.5 * (lo + hi) + math.pi) % TWO_PI - math.pi
        return abs(d) <= 0.5 * (hi - lo) + self.tolerance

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
