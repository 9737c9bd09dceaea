"""Bumpless re-entry (core/reentry.py), the following-error alarm and the saturation watchdog (core/safety.py)."""
import math

import pytest

from fts_control.core import laws
from fts_control.core import params as P
from fts_control.core.closed_loop import ClosedLoop
from fts_control.core.config import OutputLimits, SafetyLimits
from fts_control.core.controller import Controller
from fts_control.core.output_stage import CLAMP, NOT_LIMITED, SLEW, OutputStage
from fts_control.core.reentry import ReentryBlend, rebase
from fts_control.core.safety import FAULT, InputGuard, SafeController, Watchdog

pytestmark = pytest.mark.unit
TS, NS, W = 1e-4, 100_000, 4.0 * math.pi


def test_blend_is_a_quintic_from_the_start_state_to_zero():
    b = ReentryBlend(TS, 3e-3)
    b.start(2e-6, -1e-3, 50.0)
    r = b.eval(0.0)
    assert r == pytest.approx((2e-6, -1e-3, 50.0))
    r, dr, ddr = b.eval(3e-3 - 1e-9)                    # C2 at the end: r, r', r'' all go to 0
    assert abs(r) < 1e-15 and abs(dr) < 1e-9 and abs(ddr) < 1e-3
    assert b.eval(3e-3) == (0.0, 0.0, 0.0)
    for _ in range(b.n):
        b.advance()
    assert not b.active and b.eval(0.0) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("law", ["pid", "smc", "asmc"])
def test_rebase_makes_the_law_ask_for_the_held_output(law):
    p = P.load("nominal", overrides={"law": law})
    lw = laws.build(law, p)
    b = p["model.b"] if "model.b" in p else 1.0 / Controller(p).inv_b
    lw.step(3e-6, 1e-3, 1e-6, 2e-3, 10.0)               # some integrator state
    x1, x2, yd, vd, ad, u_ilc, u_out = 5e-6, -2e-3, -20e-6, 4e-3, -300.0, 7.0, 1.234
    r0, dr0, ddr0 = rebase(lw, b, u_out, x1, x2, yd, vd, ad, u_ilc)
    saved = (getattr(lw, "integral", None), getattr(lw, "i_term", None))
    u = lw.step(x1, x2, yd + r0, vd + dr0, ad + ddr0, True) + u_ilc / b    # hold: the integrator as at the re-base
    assert (getattr(lw, "integral", None), getattr(lw, "i_term", None)) == saved
    assert u == pytest.approx(u_out, rel=1e-9, abs=1e-9)


def test_coast_is_the_open_loop_prediction_commit_would_make():
    p = P.load("nominal")
    a, c = Controller(p).observer, Controller(p).observer
    for ob in (a, c):
        ob.update(1e-6)
        ob.commit(0.5)
    a.coast(7, 0.5)
    for _ in range(7):              # the same without measurements: correct with the prior's own y (no innovation)
        c.update(c.x[0])
        c.commit(0.5)
    assert a.x == pytest.approx(c.x, rel=1e-9, abs=1e-15)


class Stub:
    """A controller replaying a hand-made trace of (following error, output stage verdict)."""

    def __init__(self, trace):
        p = P.load("nominal")
        self.output = OutputStage(OutputLimits.from_params(p), TS)
        self.ts, self.trace, self.k = TS, list(trace), 0
        self.boundaries, self.learning, self.ilc, self.eta_hat = 0, True, None, 0.0
        self.e = self.e_follow = 0.0
        self.limited = NOT_LIMITED
        self.reentered = []
        self.gone = []              # slots gone by unseen, as told to the behind guard
        self.rebases = self.refused_updates = 0

    def step(self, y, theta, omega):
        self.e_follow, self.limited = self.trace[self.k]
        self.e = self.e_follow
        self.k += 1
        return 0.0

    def set_learning(self, on):
        self.learning = on

    def restart(self):
        pass

    def reenter(self, u, missed=0, unanswered=False):
        self.reentered.append((u, missed))

    def gone_by(self, missed):
        self.gone.append(missed)


def safe_on(trace, **ov):
    lim = SafetyLimits.from_params(P.load("nominal", overrides=ov))
    ctrl = Stub(trace)
    return SafeController(ctrl, InputGuard.from_limits(lim), Watchdog.from_limits(lim), 0.0, lim), ctrl


def feed(s, n, omega=W, k0=0):
    for k in range(k0 + 1, k0 + n + 1):
        s.step(0.0, (k * W * TS) % (2 * math.pi), omega, k * NS, k * TS)


def test_following_error_alarm_latches_its_own_cause():
    s, _ = safe_on([(24.9e-6, NOT_LIMITED)] * 10 + [(-25.2e-6, NOT_LIMITED)] + [(0.0, NOT_LIMITED)] * 5)
    feed(s, 10)
    assert not s.faulted and s.max_following_error == pytest.approx(24.9e-6)
    feed(s, 6, k0=10)
    st = s.status()
    assert s.faulted and st["state"] == FAULT and st["following_error_trips"] == 1 and st["saturation_trips"] == 0
    assert s.fault_reason.startswith("following error: |e| = 25.2 um > safety.following_error_max 25 um")
    assert not s.controller.learning                    # learning and eta_hat frozen
    assert s.fault_samples == 5                         # the ramp to the safe voltage from the next sample


def test_saturation_watchdog_counts_clamp_and_slew_over_the_window():
    # 19 of every 100 samples limited: never trips; the 20th in a window does
    ok = ([(0.0, CLAMP)] * 10 + [(0.0, SLEW)] * 9 + [(0.0, NOT_LIMITED)] * 81) * 3
    s, _ = safe_on(ok + [(0.0, SLEW)] * 20 + [(0.0, NOT_LIMITED)] * 3)
    feed(s, 300)
    assert not s.faulted
    feed(s, 20, k0=300)
    assert s.faulted and s.status()["saturation_trips"] == 1 and s.fault_reason.startswith(
        "saturation: 20 of the last 100 samples on the clamp or the slew limit")
    s, _ = safe_on([(0.0, CLAMP)] * 200, **{"safety.saturation_fraction": 0.0, "safety.following_error_max": 0.0})
    feed(s, 200)
    assert not s.faulted                                # 0: off


def test_reset_fault_is_refused_while_the_cause_persists():
    s, _ = safe_on([(30e-6, NOT_LIMITED)] + [(0.0, NOT_LIMITED)] * 100)
    feed(s, 1)
    assert s.faulted
    feed(s, 5, omega=0.0, k0=1)                         # the spindle now stands
    assert not s.reset_fault(6 * TS) and s.last_refusal.startswith("spindle still stopped")
    feed(s, 5, k0=6)
    assert not s.reset_fault(11 * TS + 5.0) and s.last_refusal.startswith("stream stale")
    assert s.reset_fault(11 * TS) and not s.faulted and s.controller.reentered[-1] == (s.u, 0)


def test_a_gap_coasts_and_reenters_and_reactivation_rearms_the_watchdog():
    s, ctrl = safe_on([(0.0, NOT_LIMITED)] * 100, **{"safety.watchdog_timeout": 0.1,
                                                               "safety.stamp_window": 0.1})
    feed(s, 5)
    feed(s, 5, k0=65)                                   # samples 6..65 lost
    assert ctrl.reentered == [(s.u, 60)] and ctrl.gone == [60] and not s.faulted      # (lost: told to the behind guard)
    s, ctrl = safe_on([(0.0, NOT_LIMITED)] * 100)
    feed(s, 5)
    s.reactivate()                                      # after a deactivate: the stamps went on meanwhile
    feed(s, 5, k0=5000)
    assert not s.faulted and ctrl.reentered[-1] == (s.u, 0)


@pytest.mark.parametrize("law", ["pid", "smc", "asmc", "ilc_asmc"])
def test_no_alarm_and_no_limiting_in_a_nominal_run(law):
    p = P.load("nominal", overrides={"law": law})
    safe = SafeController.from_params(p)
    ctrl = safe.controller
    k = [0]

    class Loop:                                         # the closed loop through the safety layer
        yd, path = 0.0, ctrl.path

        def step(self, y, theta, omega):
            k[0] += 1
            u = safe.step(y, theta, omega, k[0] * NS, k[0] * TS)
            self.yd = ctrl.yd
            return u

    list(ClosedLoop(p, Loop()).run(2))
    st = safe.status()
    assert not safe.faulted and st["limited"] == 0 and ctrl.rebases == 0 and ctrl.reentries == 0
    assert st["max_following_error"] < 0.5 * p["safety.following_error_max"]
