"""What a free-running drive's DAC puts out at a latch that found no new command (issue 12, ``dac.on_missing``).

A real-time loop on a general-purpose host misses some latches, and on this 2-core machine they come in runs:
a stall of the hot thread (the GIL held by the slow thread, the kernel) leaves 4-15 latches in a row without a
command.  What the drive does then is the rig's (its FPGA or EtherCAT slave), and the controller's predictor
has to assume the same (:meth:`fts_control.core.controller.Controller.mark_late`):

* ``hold``: the last voltage stays on.  Over a run of 6 latches (0.6 ms) of the 40 Hz, 20 um stroke the voltage
  lags its path by up to ~15 %: the tool is pushed off by hundreds of nm, and the learning cannot remove it;
* ``extrapolate``: a first-order hold, u = d1 + (d1 - d2) from the last two voltages on the DAC, the step
  bounded by ``dac.extrapolate_slew`` (the nominal command steps by at most 0.07-0.1 V a sample; a jump just
  before a stall, a swap or a re-entry, is not continued), for at most ``dac.extrapolate_max`` latches in a
  row (then the last one held: a stalled controller's slope is not continued into the clamp).  A smooth
  command is continued to second order.

Measured offline (ILC-ASMC, nominal, iteration 8; the controller stalled for runs of samples, 1 % of them, then
coasting through the gap as in the loop): stalls of 6 samples hold 101 nm, extrapolate 34 nm; of 15 samples
hold 512 nm, extrapolate 142 nm (``dac.extrapolate_max`` 5: 265, 20: 103); none: 2.26 nm.  Pure (no rclpy): the
simulator's DAC and the controller's predictor both run this class.
"""
from __future__ import annotations

from typing import Any, Mapping

MODES = ("hold", "extrapolate")


class DacFallback:
    """The DAC's last two voltages and the rule for a latch without a new command."""

    __slots__ = ("extrapolate", "max_run", "slew", "d1", "d2", "run")

    def __init__(self, mode: str, max_run: int, slew: float) -> None:
        if mode not in MODES:
            raise ValueError(f"dac.on_missing must be one of {', '.join(MODES)}, got {mode!r}")
        if max_run < 0:
            raise ValueError(f"dac.extrapolate_max must be >= 0, got {max_run!r}")
        if not slew >= 0.0:
            raise ValueError(f"dac.extrapolate_slew must be >= 0, got {slew!r}")
        self.extrapolate = mode == "extrapolate"
        self.max_run = int(max_run)
        self.slew = float(slew)
        self.d1 = self.d2 = 0.0          # the voltages of the last and the one-before-last interval, V
        self.run = 0                     # latches in a row without a new command

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> DacFallback:
        return cls(str(p["dac.on_missing"]), int(p["dac.extrapolate_max"]), float(p["dac.extrapolate_slew"]))

    def put(self, u: float) -> float:
        """A new command reached the DAC at this latch: ``u`` is on for the interval."""
        self.d2, self.d1 = self.d1, u
        self.run = 0
        return u

    def missing(self) -> float:
        """No new command at this latch: the voltage the rule puts on for the interval."""
        u = self.d1
        if self.extrapolate and self.run < self.max_run:
            step = self.d1 - self.d2      # bounded: a jump just before a stall (a swap, a re-entry) is not continued
            u = self.d1 + (step if -self.slew <= step <= self.slew else (self.slew if step > 0 else -self.slew))
        self.run += 1
        self.d2, self.d1 = self.d1, u
        return u

    def state(self) -> tuple[float, float, int]:
        return self.d1, self.d2, self.run

    def restore(self, state: tuple[float, float, int]) -> None:
        self.d1, self.d2, self.run = state
