"""The spindle angle at a sample time, from a lower-rate spindle phase stream.

The simulator (or a CNC) publishes the spindle phase every few samples; the
controller and the supervisor extrapolate theta = theta_m + omega_m (t - t_m) to
each encoder sample.  At constant speed this is exact to rounding; with a speed
ripple of +-5 % the error over 1 ms is below 1e-6 rad (0.5 nm of tool path).
An angle within 1e-9 revolution of the index counts as past it, the same rule as
the simulated spindle (fts_sim.spindle), so both see the index on the same sample.
"""
from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap(theta: float) -> float:
    r = math.floor(theta / TWO_PI + 1e-9)
    theta -= r * TWO_PI
    return theta if theta > 0.0 else 0.0


class PhaseTracker:
    __slots__ = ("theta", "omega", "t_ns", "valid")

    def __init__(self) -> None:
        self.theta = 0.0
        self.omega = 0.0
        self.t_ns = 0
        self.valid = False

    def update(self, theta: float, omega: float, t_ns: int) -> None:
        self.theta, self.omega, self.t_ns, self.valid = theta, omega, t_ns, True

    def at(self, t_ns: int) -> float:
        """theta at t_ns (rad, [0, 2 pi))."""
        dt = (t_ns - self.t_ns) * 1e-9
        if dt == 0.0:
            return self.theta
        return wrap(self.theta + self.omega * dt)
