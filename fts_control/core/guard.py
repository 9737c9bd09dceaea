"""The input guard: a sample is validated before it reaches the controller.

A NaN from a dropped message, a glitching encoder or an impossible spindle speed
must not reach eq. (4)'s state estimate, the laws or the learned signal (an
integrator over many revolutions keeps a bad sample for the rest of the part).
Plain floats: one chained comparison per value on the accepted path.
"""
from __future__ import annotations

import math
from numbers import Integral
from typing import Any

from .config import SafetyLimits

TWO_PI = 2.0 * math.pi
INF = math.inf


class InputGuard:
    """Validates one sample: y (m), theta (rad, [0, 2 pi)), omega (rad/s, [0, omega_max]), stamp (int ns).

    A rejected sample is counted under the first reason that applies (so the
    counts add up to ``rejected``) and does not advance the last stamp: only
    accepted samples define "newer".  Stamps are Python ints (sec * 10**9 +
    nanosec of a ROS time); other integer types (numpy) take a slower path.
    """

    REASONS = ("y_nan", "y_inf", "y_range", "theta_nan", "theta_inf", "theta_range",
               "omega_nan", "omega_inf", "omega_negative", "omega_range",
               "stamp_invalid", "stamp_duplicate", "stamp_backwards")

    __slots__ = ("y_max", "omega_max", "last_stamp", "accepted", "rejected", "counts", "last_reason")

    def __init__(self, y_max: float, omega_max: float) -> None:
        if not (y_max > 0.0 and omega_max >= 0.0):
            raise ValueError(f"InputGuard: need y_max > 0 and omega_max >= 0, got {y_max}, {omega_max}")
        self.y_max = float(y_max)
        self.omega_max = float(omega_max)
        self.counts: dict[str, int] = dict.fromkeys(self.REASONS, 0)
        self.reset()

    @classmethod
    def from_limits(cls, limits: SafetyLimits) -> InputGuard:
        """``safety.y_max`` and ``safety.omega_max``."""
        return cls(limits.y_max, limits.omega_max)

    def reset(self) -> None:
        """Forget the last stamp and the counts."""
        self.restart()
        self.accepted = 0
        self.rejected = 0
        for k in self.counts:
            self.counts[k] = 0
        self.last_reason = ""

    def restart(self) -> None:
        """Forget the last stamp only: a new stream (a restarted simulator's clock starts again at 0)."""
        self.last_stamp: int | float = -INF

    def check(self, y: float, theta: float, omega: float, stamp_ns: int) -> bool:
        """True if the sample may reach the controller.  NaN fails every comparison: one test each."""
        ym = self.y_max
        if (-ym <= y <= ym and 0.0 <= theta < TWO_PI and 0.0 <= omega <= self.omega_max
                and type(stamp_ns) is int and stamp_ns > self.last_stamp):
            self.last_stamp = stamp_ns
            self.accepted += 1
            return True
        if isinstance(stamp_ns, Integral) and type(stamp_ns) is not int and not isinstance(stamp_ns, bool):
            return self.check(y, theta, omega, int(stamp_ns))
        self._reject(y, theta, omega, stamp_ns)
        return False

    def _reject(self, y: float, theta: float, omega: float, stamp_ns: Any) -> None:
        ym = self.y_max
        if y != y:
            r = "y_nan"
        elif y == INF or y == -INF:
            r = "y_inf"
        elif not -ym <= y <= ym:
            r = "y_range"
        elif theta != theta:
            r = "theta_nan"
        elif theta == INF or theta == -INF:
            r = "theta_inf"
        elif not 0.0 <= theta < TWO_PI:
            r = "theta_range"
        elif omega != omega:
            r = "omega_nan"
        elif omega == INF or omega == -INF:
            r = "omega_inf"
        elif omega < 0.0:
            r = "omega_negative"
        elif not omega <= self.omega_max:
            r = "omega_range"
        elif type(stamp_ns) is not int:       # float, bool, None...: not a stamp
            r = "stamp_invalid"
        elif stamp_ns == self.last_stamp:
            r = "stamp_duplicate"
        else:
            r = "stamp_backwards"
        self.counts[r] += 1
        self.rejected += 1
        self.last_reason = r
