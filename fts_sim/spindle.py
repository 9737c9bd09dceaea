"""The spindle: speed (rpm), optional speed ripple, and its phase.

omega(t) = omega0 (1 + r sin(2 pi f_r t)) integrates in closed form, so the
angle does not drift over hours of samples.  One revolution is one ILC
iteration (paper §5.3: 0.5 s at 120 rpm = 5000 samples at 10 kHz).
"""
from __future__ import annotations

import math

from fts_control.core.config import SpindleConfig

TWO_PI = 2.0 * math.pi


class Spindle:
    __slots__ = ("omega0", "ripple", "w_r", "t_base", "angle_base", "theta", "omega", "revolution", "_total")

    def __init__(self, rpm: float, ripple: float, ripple_hz: float) -> None:
        """``rpm``; ``ripple``: relative amplitude of the speed ripple at ``ripple_hz`` (0: constant speed)."""
        if not (math.isfinite(rpm) and rpm >= 0.0):
            raise ValueError(f"spindle.rpm must be finite and >= 0, got {rpm!r}")
        self.omega0 = rpm * TWO_PI / 60.0
        self.ripple = ripple
        self.w_r = TWO_PI * ripple_hz
        self.t_base = 0.0
        self.angle_base = 0.0
        self._total = 0.0
        self.theta = 0.0
        self.omega = self.omega0
        self.revolution = 0
        self.advance_to(0.0)

    @classmethod
    def from_config(cls, cfg: SpindleConfig) -> Spindle:
        return cls(cfg.rpm, cfg.ripple, cfg.ripple_hz)

    def _angle(self, t: float) -> float:
        tau = t - self.t_base
        a = self.angle_base + self.omega0 * tau
        if self.ripple and self.w_r:
            a += self.omega0 * self.ripple * (math.cos(self.w_r * self.t_base) - math.cos(self.w_r * t)) / self.w_r
        return a

    def advance_to(self, t: float) -> None:
        total = self._angle(t)
        self._total = total
        # an angle within 1e-9 rev of the index counts as past it: k Ts omega lands on 2 pi
        # only to the last bit, and a revolution must be exactly its samples long
        rev = int(total / TWO_PI + 1e-9)
        self.revolution = rev
        theta = total - rev * TWO_PI
        self.theta = theta if theta > 0.0 else 0.0
        w = self.omega0
        if self.ripple and self.w_r:
            w *= 1.0 + self.ripple * math.sin(self.w_r * t)
        self.omega = w

    def set_rpm(self, rpm: float, t: float) -> None:
        """Change speed at time t, keeping the angle continuous (a CNC speed change)."""
        if not (math.isfinite(rpm) and rpm >= 0.0):
            raise ValueError(f"spindle rpm must be finite and >= 0, got {rpm!r}")
        self.angle_base = self._angle(t)
        self.t_base = t
        self.omega0 = rpm * TWO_PI / 60.0
        self.advance_to(t)

    @property
    def total_angle(self) -> float:
        return self._total
