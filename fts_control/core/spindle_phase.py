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
"""
from __future__ import annotations

import math
from collections import deque

TWO_PI = 2.0 * math.pi


def wrap(theta: float) -> float:
    r = math.floor(theta / TWO_PI + 1e-9)
    theta -= r * TWO_PI
    return theta if theta > 0.0 else 0.0


class PhaseTracker:
    """Phase messages in, theta at any recent sample time out."""

    def __init__(self, history: int = 2000) -> None:
        self._hist: deque[tuple[int, float, float, float]] = deque(maxlen=history)
        self.theta = 0.0
        self.omega = 0.0
        self.alpha = 0.0
        self.t_ns = 0

    @property
    def valid(self) -> bool:
        return bool(self._hist)

    @property
    def newest_ns(self) -> int:
        return self._hist[-1][0] if self._hist else -1

    def update(self, theta: float, omega: float, t_ns: int) -> None:
        h = self._hist
        if h and t_ns <= h[-1][0]:
            return                          # duplicate or out of order: keep the stream monotonic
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

    def at(self, t_ns: int) -> float:
        """theta at t_ns (rad, [0, 2 pi)) from the current message (call select first)."""
        dt = (t_ns - self.t_ns) * 1e-9
        theta, omega = self.theta, self.omega
        if dt == 0.0 or not (0.0 <= theta < TWO_PI) or not math.isfinite(omega):
            return theta            # a bad phase value is passed on as it is: the receiver's guard rejects it
        return wrap(theta + (omega + 0.5 * self.alpha * dt) * dt)
