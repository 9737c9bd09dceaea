"""The one output stage between the laws and the DAC: clamp, slew limit, anti-windup policy.

Every sample the request u_req of the law (eq. 7 or the PID) plus the learned signal
(eq. 22, u_ILC / b) passes through

    u_k = min(max(u_req, lo_k), hi_k),  hi_k = min(u_{k-1} + du, u_max),  lo_k = max(u_{k-1} - du, u_min)

with du = slew_rate T; a non-finite request (NaN, inf) holds u_{k-1}.  :meth:`OutputStage.limit`
returns the output *and why* it differs from the request (:data:`CLAMP`, :data:`SLEW`,
:data:`NONFINITE`, or ``""`` when it does not), so the caller decides what its
integrators do from one verdict instead of from flags set by several objects.

What the integrators do while the output is limited is the anti-windup strategy,
named as control_toolbox names its ``AntiWindupStrategy``:

* ``conditional_integration`` (the default): in the sample after a limited one the
  surface integral of eq. (6), the PID integral and eta_hat of eq. (10) stand still,
  and the limited sample's error is not recorded for the ILC update of eq. (26) (the
  error is the limiter's, not the law's);
* ``none``: they go on integrating and the ILC learns the limited samples too.

A non-finite request always holds them (whatever the strategy): it is a fault, not
saturation.  control_toolbox's ``back_calculation`` is not offered: it needs a
tracking gain per integrator, and eq. (10)'s eta_hat has no output to track.

Plain floats; the unlimited path is four comparisons (``python -m fts_control.bench_core``
prints the cost of a whole control step).
"""
from __future__ import annotations

import math
from enum import Enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .config import OutputLimits


class AntiWindup(str, Enum):
    """What the integrators do while the output stage limits (control_toolbox's names)."""

    NONE = "none"
    CONDITIONAL_INTEGRATION = "conditional_integration"


NOT_LIMITED = ""
CLAMP = "clamp"          # held at u_min or u_max
SLEW = "slew"            # held at u_{k-1} +- slew_rate T
NONFINITE = "nonfinite"  # the request was NaN or inf: u_{k-1} held


def holds_integrators(strategy: AntiWindup) -> dict[str, bool]:
    """For each verdict of :meth:`OutputStage.limit`: do the integrators stand still next sample?"""
    freeze = AntiWindup(strategy) is AntiWindup.CONDITIONAL_INTEGRATION
    return {NOT_LIMITED: False, CLAMP: freeze, SLEW: freeze, NONFINITE: True}


class OutputStage:
    """Clamp to [u_min, u_max] and limit the change to ``slew_rate * ts`` per sample (V).

    The range wins over the slew: a range narrowed by :meth:`configure` takes effect
    at once (the DAC would clip anyway).  ``u`` is the output held now.
    """

    __slots__ = ("u_min", "u_max", "slew_rate", "ts", "du", "anti_windup", "holds", "u", "clamped", "slewed",
                 "nonfinite")

    def __init__(self, limits: OutputLimits, ts: float, u0: float = 0.0) -> None:
        if not ts > 0.0:
            raise ValueError(f"OutputStage: need ts > 0, got {ts}")
        self.ts = float(ts)
        self.u = 0.0
        self.configure(limits)
        self.clamped = 0        # samples held at the range
        self.slewed = 0         # samples held at the slew limit
        self.nonfinite = 0      # non-finite requests held
        self.reset(u0)

    def configure(self, limits: OutputLimits) -> None:
        """New limits (live parameters): the held output moves into a narrowed range at once."""
        u_min, u_max, slew = float(limits.u_min), float(limits.u_max), float(limits.slew_rate)
        if not (u_min < u_max and slew > 0.0):
            raise ValueError(f"OutputStage: need u_min < u_max and slew_rate > 0 (got {u_min}, {u_max}, {slew})")
        strategy = AntiWindup(limits.anti_windup)   # ValueError for a name control_toolbox's set lacks here
        self.u_min, self.u_max, self.slew_rate = u_min, u_max, slew
        self.du = slew * self.ts                    # V per sample
        self.anti_windup = strategy
        self.holds = holds_integrators(strategy)
        self.u = min(max(self.u, u_min), u_max)

    def reset(self, u0: float = 0.0) -> None:
        """The output the hardware holds now (0 V at start-up)."""
        u0 = float(u0) if math.isfinite(u0) else 0.0
        self.u = min(max(u0, self.u_min), self.u_max)

    @property
    def limited(self) -> int:
        """Samples limited so far, for any reason."""
        return self.clamped + self.slewed + self.nonfinite

    def limit(self, u: float) -> tuple[float, str]:
        """The output for the request ``u`` this sample, and why it differs (``""``: it does not)."""
        prev = self.u
        du = self.du
        if self.u_min <= u <= self.u_max and prev - du <= u <= prev + du:
            self.u = u
            return u, NOT_LIMITED
        return self._limited(u, prev, du)

    def _limited(self, u: float, prev: float, du: float) -> tuple[float, str]:
        hi, lo = prev + du, prev - du
        if not math.isfinite(u):                # NaN or inf: something upstream broke, not saturation
            why, u = NONFINITE, prev
        elif u > hi or u > self.u_max:
            why = CLAMP if hi >= self.u_max else SLEW
            u = self.u_max if why is CLAMP else hi
        else:
            why = CLAMP if lo <= self.u_min else SLEW
            u = self.u_min if why is CLAMP else lo
        if why is CLAMP:
            self.clamped += 1
        elif why is SLEW:
            self.slewed += 1
        else:
            self.nonfinite += 1
        self.u = u
        return u, why

    def ramp(self, target: float, max_step: float) -> float:
        """Move toward ``target`` (clamped into range) by at most ``max_step`` (<= one sample's step)."""
        prev = self.u
        target = min(max(target, self.u_min), self.u_max) if target == target else prev
        step = min(max(max_step, 0.0), self.du)
        if target > prev + step:
            target = prev + step
        elif target < prev - step:
            target = prev - step
        self.u = target
        return target
