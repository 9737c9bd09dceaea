"""The per-sample guard around :class:`~fts_control.core.controller.Controller`.

A piezo next to a diamond tool: a NaN from a dropped message, a glitching
encoder or a spindle that stops must not become a voltage step, and must not be
*learned*: the ILC memory and eta_hat are integrators over many revolutions, a
single bad sample in them stays for the rest of the part.  So:

* :class:`InputGuard` rejects a sample before it reaches the controller
  (non-finite, out of range, duplicate or out-of-order stamp);
* :class:`Watchdog` notices samples that stop coming or a stopped spindle and
  latches a fault until someone resets it;
* :class:`OutputLimiter` clamps and slew-limits the voltage;
* :class:`SafeController` puts them together: rejected samples hold the last
  output, a fault ramps to ``safe_voltage`` and freezes learning, and the
  learned signal is never touched by any of it.

Plain Python floats, no clock of its own: every time is passed in (``now_s``,
seconds of a monotonic or simulated clock; stamps in integer nanoseconds), so
the same code runs against sim time, in tests, and behind the node.  Per-sample
cost is a few comparisons per stage (measure: ``python -m fts_control.core.safety``).
"""
from __future__ import annotations

import math
from numbers import Integral
from typing import Any, Mapping

TWO_PI = 2.0 * math.pi
INF = math.inf

# defaults, also the proposed parameter defaults (see from_params)
DEFAULT_Y_MAX = 1e-3            # m: 20x the FTS stroke; beyond it the encoder is wrong, not the tool
DEFAULT_OMEGA_MAX = 1200.0      # rad/s: above the 10000 rpm the spindle parameters allow
DEFAULT_SLEW_RATE = 2.0e4       # V/s: nominal runs reach 0.7 V per sample (7e3 V/s) at start-up
DEFAULT_STOP_OMEGA = 1.0        # rad/s (~10 rpm; nominal is 12.6 rad/s, -50 % ripple still 6.3)
DEFAULT_STOP_TIME = 0.1         # s
DEFAULT_SAFE_VOLTAGE = 0.0      # V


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

    def __init__(self, y_max: float = DEFAULT_Y_MAX, omega_max: float = DEFAULT_OMEGA_MAX) -> None:
        if not (y_max > 0.0 and omega_max >= 0.0):
            raise ValueError(f"InputGuard: need y_max > 0 and omega_max >= 0, got {y_max}, {omega_max}")
        self.y_max = float(y_max)
        self.omega_max = float(omega_max)
        self.counts: dict[str, int] = dict.fromkeys(self.REASONS, 0)
        self.reset()

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> InputGuard:
        return cls(p.get("safety.y_max", DEFAULT_Y_MAX), p.get("safety.omega_max", DEFAULT_OMEGA_MAX))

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


WAITING, OK, FAULT = "WAITING", "OK", "FAULT"


class Watchdog:
    """Stale or missing samples and a stopped spindle; a fault latches until :meth:`reset`.

    * stale: more than ``timeout_s`` of ``now_s`` since the last *valid* sample
      (so a stream of rejected samples is as good as none); checked on every
      sample and on :meth:`check`;
    * missing: a gap of more than ``timeout_s`` between the stamps of two valid
      samples (samples lost upstream, even if the survivors arrive on time);
    * clock backwards: ``now_s`` more than ``timeout_s`` before the last valid
      sample's (sim time restarted): the stale check could never fire again;
    * spindle stopped: omega < ``stop_omega`` for more than ``stop_time_s``.
      Armed only once the spindle has run above the threshold since start-up or
      the last reset: a spindle that has not started yet has not stopped.

    ``timeout_s = inf`` or ``stop_time_s = inf`` disables that check.  Before the
    first valid sample the state is WAITING (no fault: the controller may start
    before the encoder).  A tolerance of 1 ns + 1 ppm absorbs the rounding of
    float clocks (k * 1e-4 s minus (k - 2) * 1e-4 s is not exactly 2e-4 s).
    """

    __slots__ = ("timeout_s", "stop_omega", "stop_time_s", "state", "faulted", "reason", "trips",
                 "_timeout_ns", "_timeout_cmp", "_stop_cmp", "_armed", "_spun", "_slow_since",
                 "_last_stamp", "_last_now", "fault_time")

    def __init__(self, timeout_s: float = 2e-4, stop_omega: float = DEFAULT_STOP_OMEGA,
                 stop_time_s: float = DEFAULT_STOP_TIME) -> None:
        if not (timeout_s > 0.0 and stop_time_s >= 0.0 and stop_omega >= 0.0):
            raise ValueError("Watchdog: need timeout_s > 0, stop_time_s >= 0, stop_omega >= 0")
        self.timeout_s = float(timeout_s)
        self.stop_omega = float(stop_omega)
        self.stop_time_s = float(stop_time_s)
        self._timeout_ns = round(timeout_s * 1e9) if math.isfinite(timeout_s) else INF
        self._timeout_cmp = timeout_s * (1.0 + 1e-6) + 1e-9
        self._stop_cmp = stop_time_s * (1.0 + 1e-6) + 1e-9
        self.trips = 0
        self.reset()

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> Watchdog:
        ts = float(p.get("sample_time", 1e-4))
        return cls(p.get("safety.watchdog_timeout", 2.0 * ts), p.get("safety.spindle_stop_omega", DEFAULT_STOP_OMEGA),
                   p.get("safety.spindle_stop_time", DEFAULT_STOP_TIME))

    def reset(self) -> None:
        """Clear the latch; back to WAITING as at start-up (stale and stop checks re-arm)."""
        self.state = WAITING
        self.faulted = False
        self.reason = ""
        self.fault_time = math.nan
        self._armed = False
        self._spun = False
        self._slow_since: float | None = None
        self._last_stamp = 0
        self._last_now = -INF

    def trip(self, reason: str, now_s: float = math.nan) -> bool:
        """Latch a fault (the first reason is kept: the cause, not its consequences).  Returns False."""
        if not self.faulted:
            self.faulted = True
            self.state = FAULT
            self.reason = reason
            self.fault_time = now_s
            self.trips += 1
        return False

    def sample(self, stamp_ns: int, now_s: float, omega: float) -> bool:
        """A valid sample arrived; False if the watchdog is (now) faulted."""
        if self.faulted:
            return False
        if self._armed:
            gap = stamp_ns - self._last_stamp
            if gap > self._timeout_ns:
                return self.trip(f"missing samples: stamp gap {gap * 1e-9:.6g} s > timeout {self.timeout_s:.6g} s",
                                 now_s)
            age = now_s - self._last_now
            if age > self._timeout_cmp:
                return self.trip(f"stale: no valid sample for {age:.6g} s (timeout {self.timeout_s:.6g} s)", now_s)
            if age < -self._timeout_cmp:
                return self._backwards(age, now_s)
        else:
            self._armed = True
            self.state = OK
        if omega < self.stop_omega:
            if self._spun:
                since = self._slow_since
                if since is None:
                    self._slow_since = now_s
                elif now_s - since > self._stop_cmp:
                    return self.trip(f"spindle stopped: omega {omega:.6g} rad/s < {self.stop_omega:.6g} rad/s "
                                     f"for {now_s - since:.6g} s", now_s)
        else:
            self._spun = True
            self._slow_since = None
        self._last_stamp = stamp_ns
        self._last_now = now_s
        return True

    def check(self, now_s: float) -> bool:
        """No valid sample now: is the last one too old?  False if faulted."""
        if self.faulted:
            return False
        if self._armed:
            age = now_s - self._last_now
            if age > self._timeout_cmp:
                return self.trip(f"stale: no valid sample for {age:.6g} s (timeout {self.timeout_s:.6g} s)", now_s)
            if age < -self._timeout_cmp:
                return self._backwards(age, now_s)
        return True

    def _backwards(self, age: float, now_s: float) -> bool:
        return self.trip(f"clock went backwards by {-age:.6g} s (restarted time source?)", now_s)


class OutputLimiter:
    """Clamp to [u_min, u_max] and limit the change to ``slew_rate * ts`` per sample.

    ``limited`` tells the caller that the output is not what the law asked for,
    so the law's integrators must stand still (anti-windup).  The range wins
    over the slew: a range narrowed by :meth:`set_range` takes effect at once
    (the DAC would clip anyway).  A non-finite request holds the last output.
    """

    __slots__ = ("u_min", "u_max", "slew_rate", "ts", "du", "u", "limited", "count", "nonfinite")

    def __init__(self, u_min: float, u_max: float, slew_rate: float, ts: float, u0: float = 0.0) -> None:
        if not (u_min < u_max and slew_rate > 0.0 and ts > 0.0):
            raise ValueError(f"OutputLimiter: need u_min < u_max, slew_rate > 0, ts > 0 "
                             f"(got {u_min}, {u_max}, {slew_rate}, {ts})")
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.slew_rate, self.ts = float(slew_rate), float(ts)
        self.du = self.slew_rate * self.ts          # V per sample
        self.count = 0                              # samples limited (clamp or slew)
        self.nonfinite = 0                          # non-finite requests held
        self.reset(u0)

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> OutputLimiter:
        return cls(p.get("u_min", -10.0), p.get("u_max", 10.0), p.get("safety.slew_rate", DEFAULT_SLEW_RATE),
                   p.get("sample_time", 1e-4))

    def reset(self, u0: float = 0.0) -> None:
        """The output the hardware holds now (0 V at start-up)."""
        u0 = float(u0) if math.isfinite(u0) else 0.0
        self.u = min(max(u0, self.u_min), self.u_max)
        self.limited = False

    def set_range(self, u_min: float, u_max: float) -> None:
        if not u_min < u_max:
            raise ValueError(f"OutputLimiter: u_min {u_min} must be below u_max {u_max}")
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.u = min(max(self.u, self.u_min), self.u_max)

    def set_slew_rate(self, slew_rate: float) -> None:
        if not slew_rate > 0.0:
            raise ValueError(f"OutputLimiter: slew_rate must be > 0, got {slew_rate}")
        self.slew_rate = float(slew_rate)
        self.du = self.slew_rate * self.ts

    def limit(self, u: float) -> float:
        """The output for a request ``u`` this sample."""
        prev = self.u
        du = self.du
        hi = prev + du
        if hi > self.u_max:
            hi = self.u_max
        lo = prev - du
        if lo < self.u_min:
            lo = self.u_min
        if u > hi:
            u = hi
        elif u < lo:
            u = lo
        elif u == u:
            self.limited = False
            self.u = u
            return u
        else:
            self.nonfinite += 1
            u = prev
        self.limited = True
        self.count += 1
        self.u = u
        return u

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


class SafeController:
    """Guard -> Controller -> limiter, with fault handling.  The learned signal is never touched.

    * a rejected sample: ``controller.step`` is not called (nothing is learned
      from it, the observer does not see it) and the last output is held;
    * a watchdog fault (or a non-finite controller output): learning and the
      adaptive gain freeze (``controller.set_learning(False)``), the output
      ramps to ``safe_voltage`` at the slew rate, and the controller is not
      stepped again until :meth:`reset_fault`;
    * after :meth:`reset_fault` the feedback state restarts (eta_hat and u_ILC
      kept) and learning resumes only after the first iteration boundary, so
      the partial revolution with the restart transient is not learned;
    * when the limiter limits: ``law.hold = True`` (the next sample's
      integrators and eta_hat stand still, as for the controller's own clamp)
      and the controller's observer is told the command actually sent.

    ``tick(now_s)`` drives the watchdog and the ramp when no samples arrive at all.
    """

    def __init__(self, controller: Any, guard: InputGuard | None = None, watchdog: Watchdog | None = None,
                 limiter: OutputLimiter | None = None, safe_voltage: float = DEFAULT_SAFE_VOLTAGE) -> None:
        self.controller = controller
        self.guard = guard if guard is not None else InputGuard()
        self.watchdog = watchdog if watchdog is not None else Watchdog(2.0 * controller.ts)
        self.limiter = limiter if limiter is not None else OutputLimiter(
            controller.u_min, controller.u_max, DEFAULT_SLEW_RATE, controller.ts)
        if not math.isfinite(safe_voltage):
            raise ValueError(f"safe_voltage must be finite, got {safe_voltage}")
        self.safe_voltage = float(safe_voltage)
        self.ts = float(controller.ts)
        self.held = 0                   # rejected samples answered with the held output
        self.fault_samples = 0          # samples answered on the fault ramp
        self.faults = 0                 # fault entries
        self.steps = 0                  # controller.step calls
        self._in_fault = False
        self._learning_before: bool | None = None
        self._resume_at: int | None = None
        self._t_out = -INF              # now_s of the last output
        self._last_good_stamp = -1
        self._gap_ns = int(1.5 * self.ts * 1e9)

    @classmethod
    def from_params(cls, p: Mapping[str, Any], controller: Any = None) -> SafeController:
        """Settings from ``safety.*`` (defaults until they are declared in params.SPECS)."""
        if controller is None:
            from .controller import Controller  # noqa: WPS433
            controller = Controller(p)
        return cls(controller, InputGuard.from_params(p), Watchdog.from_params(p), OutputLimiter.from_params(p),
                   p.get("safety.safe_voltage", DEFAULT_SAFE_VOLTAGE))

    # -- per sample ------------------------------------------------------------------------
    @property
    def u(self) -> float:
        """The output being held (V)."""
        return self.limiter.u

    def step(self, y: float, theta: float, omega: float, stamp_ns: int, now_s: float) -> float:
        """The voltage for one encoder sample: y (m), theta (rad), omega (rad/s), stamp (ns), now (s)."""
        wd = self.watchdog
        if self.guard.check(y, theta, omega, stamp_ns):
            good = wd.sample(stamp_ns, now_s, omega)
        else:
            good = False
            wd.check(now_s)
        self._t_out = now_s
        if wd.faulted:
            return self._fault_output(self.limiter.du)
        lim = self.limiter
        ctrl = self.controller
        if not good:
            self.held += 1
            return lim.u
        if self._last_good_stamp >= 0 and stamp_ns - self._last_good_stamp > self._gap_ns:
            # samples were lost or rejected in their slot: the held output left a transient that is
            # not the plant's repeatable behaviour, so this iteration is not learned from
            self._pause_learning()
        self._last_good_stamp = stamp_ns
        uc = ctrl.step(y, theta, omega)
        self.steps += 1
        u = lim.limit(uc)
        if lim.limited:
            self._on_limited(uc, u, now_s)
        if self._resume_at is not None and ctrl.boundaries >= self._resume_at:
            self._resume_learning()
        return u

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
            return self._fault_output(self.limiter.slew_rate * dt)
        return self.limiter.u

    def _pause_learning(self) -> None:
        """Stop learning until one whole iteration after this one has passed."""
        ctrl = self.controller
        if self._learning_before is None:
            self._learning_before = bool(ctrl.learning)
        ctrl.set_learning(False)
        self._resume_at = ctrl.boundaries + 1

    def _on_limited(self, uc: float, u: float, now_s: float) -> None:
        ctrl = self.controller
        ctrl.law.hold = True
        if uc != uc:
            self.watchdog.trip("controller output non-finite", now_s)
        ctrl.amend_output(u)

    def _fault_output(self, max_step: float) -> float:
        if not self._in_fault:
            self._enter_fault()
        self.fault_samples += 1
        return self.limiter.ramp(self.safe_voltage, max_step)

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

    def set_output_range(self, u_min: float, u_max: float) -> None:
        """Live u_min/u_max: the controller's clamp and the limiter's, together."""
        self.limiter.set_range(u_min, u_max)
        self.controller.u_min, self.controller.u_max = float(u_min), float(u_max)

    def reset_fault(self) -> bool:
        """Clear a latched fault (operator action); False if there was none.

        The feedback state (observer, integrators) restarts: it is stale after
        the fault.  eta_hat and the ILC memory are kept; the ILC's partial trace
        is dropped.  The guard forgets the last stamp (the stream may have
        restarted: otherwise a clock that went back to 0 is rejected for ever,
        silently, at the safe voltage).  The output continues from where the
        ramp left it, slew-limited.
        """
        if not self.watchdog.faulted and not self._in_fault:
            return False
        self.watchdog.reset()
        self.guard.restart()
        self._last_good_stamp = -1
        self._in_fault = False
        ctrl = self.controller
        ctrl.reset_state()                  # keeps eta_hat
        if ctrl.ilc is not None:
            ctrl.ilc.clear_trace()
        self._resume_at = ctrl.boundaries + 1
        return True

    def status(self) -> dict[str, Any]:
        """Counters and state for /diagnostics."""
        ctrl, g, wd, lim = self.controller, self.guard, self.watchdog, self.limiter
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
            "limited": lim.count,
            "nonfinite_commands": lim.nonfinite,
            "u": lim.u,
            "safe_voltage": self.safe_voltage,
            "learning": bool(ctrl.learning),
            "learning_resumes_at_boundary": self._resume_at,
            "eta_hat": ctrl.eta_hat,
            "ilc_iterations": ctrl.ilc.iterations if ctrl.ilc is not None else 0,
        }


def _bench(n: int = 200000) -> None:  # pragma: no cover - a measurement, run by hand
    import timeit

    from . import params as P
    from .controller import Controller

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
    g = InputGuard()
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
