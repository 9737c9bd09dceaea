"""The per-sample guard around :class:`~fts_control.core.controller.Controller`.

A piezo next to a diamond tool: a NaN from a dropped message, a glitching
encoder or a spindle that stops must not become a voltage step, and must not be
*learned*: the ILC memory and eta_hat are integrators over many revolutions, a
single bad sample in them stays for the rest of the part.  So:

* :class:`~fts_control.core.guard.InputGuard` rejects a sample before it reaches the
  controller (non-finite, out of range, duplicate or out-of-order stamp);
* :class:`~fts_control.core.watchdog.Watchdog` notices samples that stop coming or a
  stopped spindle and latches a fault until someone resets it;
* the controller's one output stage (:mod:`fts_control.core.output_stage`) clamps and
  slew-limits the voltage, and applies the anti-windup strategy;
* :class:`SafeController` puts them together: rejected samples hold the last
  output, a fault ramps to ``safe_voltage`` and freezes learning, and the
  learned signal is never touched by any of it;
* two alarms catch a loop that runs but does not track (issue 9: a limit cycle at the
  slew limit with every node reporting OK): the **following-error alarm**
  (|y - z(theta)| > ``safety.following_error_max``; while a re-entry blend started by an
  open-loop interval runs, against z(theta) + r, :mod:`fts_control.core.reentry`) and the
  **saturation watchdog** (at least ``safety.saturation_fraction`` of the last
  ``safety.saturation_window`` samples on the clamp or the slew limit); each latches a
  fault with its own cause;
* every open-loop interval ends in a bumpless re-entry (:meth:`Controller.reenter`): a
  stamp gap (the observer coasted through it with the held output), :meth:`reset_fault`,
  :meth:`reactivate`.

Plain Python floats, no clock of its own: every time is passed in (``now_s``,
seconds of a monotonic or simulated clock; stamps in integer nanoseconds), so
the same code runs against sim time, in tests, and behind the node.  Per-sample
cost is a few comparisons per stage (measure: ``python -m fts_control.core.safety``).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .config import SafetyLimits
from .controller import Controller
from .guard import InputGuard
from .output_stage import CLAMP, NONFINITE, SLEW
from .watchdog import FAULT, OK, WAITING, Watchdog

__all__ = ["FAULT", "OK", "WAITING", "InputGuard", "SafeController", "Watchdog"]

TWO_PI = 2.0 * math.pi
INF = math.inf


class SafeController:
    """Guard -> Controller (and its output stage), with fault handling.  The learned signal is never touched.

    * a rejected sample: ``controller.step`` is not called (nothing is learned
      from it, the observer does not see it) and the last output is held;
    * a watchdog fault (or a non-finite controller output): learning and the
      adaptive gain freeze (``controller.set_learning(False)``), the output
      ramps to ``safe_voltage`` at the slew rate, and the controller is not
      stepped again until :meth:`reset_fault`;
    * after :meth:`reset_fault` the feedback state restarts (eta_hat and u_ILC
      kept) and learning resumes only after the first iteration boundary, so
      the partial revolution with the restart transient is not learned;
    * clamp, slew limit and anti-windup are the controller's output stage's: one
      verdict per sample, read here only for a non-finite request.

    ``tick(now_s)`` drives the watchdog and the ramp when no samples arrive at all.
    """

    def __init__(self, controller: Controller, guard: InputGuard, watchdog: Watchdog, safe_voltage: float,
                 alarms: SafetyLimits | None = None) -> None:
        """``alarms``: the following-error alarm, the saturation watchdog and the reset's staleness
        (``safety.following_error_max``, ``saturation_fraction``, ``saturation_window``, ``liveness_timeout``);
        None: the alarms off."""
        self.controller = controller
        self.output = controller.output
        self.guard = guard
        self.watchdog = watchdog
        if not math.isfinite(safe_voltage):
            raise ValueError(f"safe_voltage must be finite, got {safe_voltage}")
        self.safe_voltage = float(safe_voltage)
        self.ts = float(controller.ts)
        self.held = 0                   # rejected samples answered with the held output
        self._held_at_good = 0          # ... as many at the last good sample
        #: the samples come from a drive whose sample clock goes on without this controller (the composed real-time
        #: loop): a gap no command answered is latches the drive served by ``dac.on_missing`` (Controller.reenter);
        #: False (offline, lockstep, topics): a gap's samples were held, as the drive holds a lost one
        self.drive_latches = False
        self.fault_samples = 0          # samples answered on the fault ramp
        self.faults = 0                 # fault entries
        self.steps = 0                  # controller.step calls
        self._in_fault = False
        self._learning_before: bool | None = None
        self._resume_at: int | None = None
        self._t_out = -INF              # now_s of the last output
        self._last_good_stamp = -1
        self._gap_ns = int(1.5 * self.ts * 1e9)
        self._short_gap = int(alarms.short_gap) if alarms is not None else 0
        self.short_gaps = 0                 # gaps of <= safety.short_gap samples coasted through
        self._ts_ns = self.ts * 1e9
        # the alarms (0: off)
        self.following_error_max = float(alarms.following_error_max) if alarms is not None else 0.0
        self.saturation_window = max(1, int(alarms.saturation_window)) if alarms is not None else 1
        self.saturation_fraction = float(alarms.saturation_fraction) if alarms is not None else 0.0
        stale_after = float(alarms.liveness_timeout) if alarms is not None else 0.0
        self._sat_limit = (max(1, math.ceil(self.saturation_fraction * self.saturation_window - 1e-9))
                           if self.saturation_fraction > 0.0 else 0)
        self._sat_ring = bytearray(self.saturation_window)
        self._sat_i = 0
        self._sat_n = 0
        self.following_error_trips = 0
        self.saturation_trips = 0
        self.max_following_error = 0.0      # m, largest |e_follow| seen while not faulted
        self.reentries = 0                  # open-loop intervals ended (gap, reset, reactivation)
        self.stale_after = max(stale_after, watchdog.timeout_s)   # reset_fault refused beyond this
        self._t_seen = -INF                 # now_s of the last sample the guard passed
        self._omega_seen = math.nan         # its spindle speed
        self.last_refusal = ""

    @classmethod
    def from_params(cls, p: Mapping[str, Any], controller: Controller | None = None) -> SafeController:
        """Guard, watchdog and safe voltage from ``safety.*`` (:class:`SafetyLimits`); the controller from ``p``."""
        limits = SafetyLimits.from_params(p)
        if controller is None:
            controller = Controller(p)
        return cls(controller, InputGuard.from_limits(limits), Watchdog.from_limits(limits), limits.safe_voltage,
                   limits)

    # -- per sample ------------------------------------------------------------------------
    @property
    def u(self) -> float:
        """The output being held (V)."""
        return self.output.u

    def step(self, y: float, theta: float, omega: float, stamp_ns: int, now_s: float) -> float:
        """The voltage for one encoder sample: y (m), theta (rad), omega (rad/s), stamp (ns), now (s)."""
        wd = self.watchdog
        if self.guard.check(y, theta, omega, stamp_ns):
            self._t_seen, self._omega_seen = now_s, omega
            good = wd.sample(stamp_ns, now_s, omega)
        else:
            good = False
            wd.check(now_s)
        self._t_out = now_s
        if wd.faulted:
            return self._fault_output(self.output.du)
        if not good:
            self.held += 1
            return self.output.u
        ctrl = self.controller
        if self._last_good_stamp >= 0 and stamp_ns - self._last_good_stamp > self._gap_ns:
            missed = int(round((stamp_ns - self._last_good_stamp) / self._ts_ns)) - 1
            if missed > 0 and self.held == self._held_at_good:
                # slots that never reached this controller (a drive that went on without it, samples lost), not
                # samples it rejected: the behind guard counts them (core/behind.py)
                ctrl.gone_by(missed)
            if 0 < missed <= self._short_gap:
                # a drive that skipped a sample or two while the controller was late: the DAC held the output,
                # the observer coasts through, the law goes on; the samples count as not the law's
                ctrl.coast(self.output.u, missed)
                self.short_gaps += 1
            else:
                # samples were lost or rejected in their slot: the held output left a transient that is
                # not the plant's repeatable behaviour, so this iteration is not learned from
                self._pause_learning()
                # ... and the law re-enters from the measured state, the observer coasted through the gap
                # (with a drive that serves its latches without a command, none answered with the held output)
                ctrl.reenter(self.output.u, missed if missed > 0 else 0,
                             unanswered=self.drive_latches and self.held == self._held_at_good)
                self.reentries += 1
        self._last_good_stamp = stamp_ns
        self._held_at_good = self.held
        u = ctrl.step(y, theta, omega)
        self.steps += 1
        why = ctrl.limited
        if why == NONFINITE:                # the stage held the last output; that is a fault, not saturation
            wd.trip("controller output non-finite", now_s)
        ef, fe = ctrl.e_follow, self.following_error_max
        a = ef if ef >= 0.0 else -ef
        if a > self.max_following_error:
            self.max_following_error = a
        if fe > 0.0 and a > fe:
            self._alarm("following error", f"|e| = {a * 1e6:.4g} um > safety.following_error_max "
                        f"{fe * 1e6:.4g} um (e = y - z(theta){' - r: re-entry blend' if ef != ctrl.e else ''})", now_s)
        if self._sat_limit:
            lim = 1 if why is CLAMP or why is SLEW else 0
            ring, i = self._sat_ring, self._sat_i
            self._sat_n += lim - ring[i]
            ring[i] = lim
            self._sat_i = i + 1 if i + 1 < self.saturation_window else 0
            if self._sat_n >= self._sat_limit:
                self._alarm("saturation", f"{self._sat_n} of the last {self.saturation_window} samples on the "
                            f"clamp or the slew limit (safety.saturation_fraction {self.saturation_fraction:g}): "
                            f"limit cycle or lost authority, last |e| = {abs(ctrl.e) * 1e6:.4g} um", now_s)
        if self._resume_at is not None and ctrl.boundaries >= self._resume_at:
            self._resume_learning()
        return u

    def _alarm(self, cause: str, detail: str, now_s: float) -> None:
        """Latch a fault with its own cause (the first cause is kept); the ramp starts at the next sample."""
        if self.watchdog.faulted:
            return
        if cause == "following error":
            self.following_error_trips += 1
        else:
            self.saturation_trips += 1
        self.watchdog.trip(f"{cause}: {detail}", now_s)

    def tick(self, now_s: float) -> float:
        """No sample this period: check the watchdog, ramp if faulted, else hold.

        The ramp advances by slew_rate * (now_s - last output), at most one
        sample's step per call: called faster than the sample rate, the ramp
        keeps to the slew rate in real time; called slower, it is slower.
        """
        faulted = not self.watchdog.check(now_s)
        dt = now_s - self._t_out
        if dt < 0.0 or dt != dt:
            dt = 0.0
        elif dt > self.ts:
            dt = self.ts
        if now_s > self._t_out:
            self._t_out = now_s
        if faulted:
            return self._fault_output(self.output.slew_rate * dt)
        return self.output.u

    def ramp_to_safe(self) -> float:
        """One sample's slew-limited step toward the safe voltage, the controller not stepped (node inactive)."""
        return self.output.ramp(self.safe_voltage, self.output.du)

    def _pause_learning(self) -> None:
        """Stop learning until one whole iteration after this one has passed."""
        ctrl = self.controller
        if self._learning_before is None:
            self._learning_before = bool(ctrl.learning)
        ctrl.set_learning(False)
        self._resume_at = ctrl.boundaries + 1

    def _fault_output(self, max_step: float) -> float:
        if not self._in_fault:
            self._enter_fault()
        self.fault_samples += 1
        return self.output.ramp(self.safe_voltage, max_step)

    def _enter_fault(self) -> None:
        self._in_fault = True
        self.faults += 1
        ctrl = self.controller
        if self._learning_before is None:
            self._learning_before = bool(ctrl.learning)
        self._resume_at = None
        ctrl.set_learning(False)

    def _resume_learning(self) -> None:
        self.controller.set_learning(bool(self._learning_before))
        self._learning_before = None
        self._resume_at = None

    # -- operator ----------------------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        return self.watchdog.faulted

    @property
    def fault_reason(self) -> str:
        """Why the latched fault tripped ("" when none)."""
        return self.watchdog.reason

    @property
    def watchdog_timeout(self) -> float:
        """safety.watchdog_timeout, s."""
        return self.watchdog.timeout_s

    def apply_live(self, p: Mapping[str, Any]) -> None:
        """Live parameters (validated by the caller): the controller's gains and output limits, the safe voltage."""
        safe_voltage = SafetyLimits.from_params(p).safe_voltage
        if not math.isfinite(safe_voltage):
            raise ValueError(f"safe_voltage must be finite, got {safe_voltage}")
        self.controller.apply_gains(p)
        self.safe_voltage = float(safe_voltage)

    def reset_refusal(self, now_s: float | None = None) -> str:
        """Why a fault may not be reset now ("" if it may): the cause persists.

        The spindle is still stopped (the last sample's omega below ``safety.spindle_stop_omega``),
        or the stream is stale (no sample the guard passed for more than ``safety.liveness_timeout``,
        at least ``safety.watchdog_timeout``, before ``now_s``; None: not checked).
        """
        wd = self.watchdog
        om = self._omega_seen
        if om == om and om < wd.stop_omega:
            return f"spindle still stopped: omega {om:.6g} rad/s < safety.spindle_stop_omega {wd.stop_omega:.6g}"
        if self._t_seen == -INF:
            return "no encoder sample has arrived yet"
        if now_s is not None and now_s - self._t_seen > self.stale_after:
            return f"stream stale: no valid sample for {now_s - self._t_seen:.6g} s (> {self.stale_after:.6g} s)"
        return ""

    def reactivate(self) -> None:
        """The output is switched on again (lifecycle activate) after it was off (ramped to the safe voltage).

        The watchdog re-arms as at start-up (the stamps went on while it was off: that gap is not
        "missing samples"), the guard forgets the last stamp, and the law re-enters bumplessly from
        the output the ramp left.  A latched fault stays latched.
        """
        if self.watchdog.faulted or self._in_fault:
            return
        self.watchdog.reset()
        self.guard.restart()
        self._last_good_stamp = -1
        self._clear_saturation()
        ctrl = self.controller
        ctrl.restart()
        ctrl.reenter(self.output.u)
        self.reentries += 1
        self._pause_learning()

    def _clear_saturation(self) -> None:
        self._sat_ring = bytearray(self.saturation_window)
        self._sat_i = self._sat_n = 0

    def reset_fault(self, now_s: float | None = None) -> bool:
        """Clear a latched fault (operator action); False if there was none or its cause persists
        (:meth:`reset_refusal`; the reason in ``last_refusal``).

        The feedback state (observer, integrators) restarts: it is stale after
        the fault.  eta_hat and the ILC memory are kept; the ILC's partial trace
        is dropped.  The guard forgets the last stamp (the stream may have
        restarted: otherwise a clock that went back to 0 is rejected for ever,
        silently, at the safe voltage).  The output continues from where the
        ramp left it, slew-limited.
        """
        if not self.watchdog.faulted and not self._in_fault:
            self.last_refusal = "no fault latched"
            return False
        why = self.reset_refusal(now_s)
        self.last_refusal = why
        if why:
            return False
        self.watchdog.reset()
        self.guard.restart()
        self._last_good_stamp = -1
        self._in_fault = False
        ctrl = self.controller
        ctrl.restart()                      # keeps eta_hat and u_ILC
        ctrl.reenter(self.output.u)         # bumpless: the law re-enters from the output the ramp left
        self.reentries += 1
        self._clear_saturation()
        self._resume_at = ctrl.boundaries + 1
        return True

    def status(self) -> dict[str, Any]:
        """Counters and state for /diagnostics."""
        ctrl, g, wd, out = self.controller, self.guard, self.watchdog, self.output
        return {
            "state": wd.state,
            "fault_reason": wd.reason,
            "fault_time": wd.fault_time,
            "faults": self.faults,
            "watchdog_trips": wd.trips,
            "accepted": g.accepted,
            "rejected": g.rejected,
            "rejected_by": dict(g.counts),
            "last_reject_reason": g.last_reason,
            "held": self.held,
            "fault_samples": self.fault_samples,
            "controller_steps": self.steps,
            "limited": out.limited,
            "clamped": out.clamped,
            "slew_limited": out.slewed,
            "nonfinite_commands": out.nonfinite,
            "u": out.u,
            "safe_voltage": self.safe_voltage,
            "learning": bool(ctrl.learning),
            "learning_resumes_at_boundary": self._resume_at,
            "eta_hat": ctrl.eta_hat,
            "ilc_iterations": ctrl.ilc.iterations if ctrl.ilc is not None else 0,
            "following_error_trips": self.following_error_trips,
            "saturation_trips": self.saturation_trips,
            "max_following_error": self.max_following_error,
            "saturated_in_window": self._sat_n,
            "reentries": self.reentries, "short_gaps": self.short_gaps,
            "rebases_on_limit": ctrl.rebases,
            "refused_ilc_updates": ctrl.refused_updates,
        }


def _bench(n: int = 200000) -> None:  # pragma: no cover - a measurement, run by hand
    import timeit

    from . import params as P

    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    w = 4.0 * math.pi
    dth = w * p["sample_time"]

    bare = Controller(p)
    st = [0.0]

    def f_bare() -> None:
        th = st[0]
        st[0] = th + dth if th + dth < TWO_PI else th + dth - TWO_PI
        bare.step(20e-6 * math.sin(20.0 * th), th, w)

    safe = SafeController.from_params(p)
    ss = [0.0, 0]

    def f_safe() -> None:
        th = ss[0]
        ss[0] = th + dth if th + dth < TWO_PI else th + dth - TWO_PI
        k = ss[1] + 1
        ss[1] = k
        safe.step(20e-6 * math.sin(20.0 * th), th, w, k * 100000, k * 1e-4)

    ls = [0.0, 0]

    def f_loop() -> None:   # the harness alone
        th = ls[0]
        ls[0] = th + dth if th + dth < TWO_PI else th + dth - TWO_PI
        k = ls[1] + 1
        ls[1] = k
        20e-6 * math.sin(20.0 * th), k * 100000, k * 1e-4

    for f in (f_bare, f_safe):
        f()
    t_loop = min(timeit.repeat(f_loop, number=n, repeat=3)) / n
    t_bare = min(timeit.repeat(f_bare, number=n, repeat=3)) / n
    t_safe = min(timeit.repeat(f_safe, number=n, repeat=3)) / n
    g = InputGuard.from_limits(SafetyLimits.from_params(p))
    gs = [0]

    def f_guard() -> None:
        k = gs[0] + 1
        gs[0] = k
        g.check(1e-6, 1.0, w, k)

    t_guard = min(timeit.repeat(f_guard, number=n, repeat=3)) / n
    print(f"Controller.step       {t_bare * 1e6:6.2f} us  (harness included)")
    print(f"SafeController.step   {t_safe * 1e6:6.2f} us  (harness included)")
    print(f"overhead              {(t_safe - t_bare) * 1e6:6.2f} us  (harness alone {t_loop * 1e6:.2f} us)")
    print(f"InputGuard.check      {t_guard * 1e6:6.2f} us")
    st_ = safe.status()
    print("status:", st_["state"], st_["fault_reason"], "rejected", st_["rejected"], "limited", st_["limited"])


if __name__ == "__main__":  # pragma: no cover
    _bench()
