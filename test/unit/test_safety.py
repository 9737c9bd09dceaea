"""The per-sample guard: input validation, watchdog, SafeController (incl. property tests); the output stage has
its own tests (test_output_stage.py)."""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fts_control.core import params as P
from fts_control.core.config import SafetyLimits
from fts_control.core.controller import Controller
from fts_control.core.output_stage import CLAMP, NONFINITE
from fts_control.core.safety import FAULT, OK, WAITING, InputGuard, SafeController, Watchdog

TWO_PI = 2.0 * math.pi
TS = 1e-4
NS = 100_000                      # one sample period in ns
W = 4.0 * math.pi                 # 120 rpm
N_BINS = 100                      # short iterations so that property tests cross boundaries and learn


def make_params(**ov):
    # N_BINS bins a revolution at 10 kHz is 6000 rpm: a 20-cycle path of 20 um would need hundreds of
    # volts and sit at the clamp, and a clamped sample is not learned from; 20 nm keeps it in range
    return P.load("nominal", overrides={"law": "ilc_asmc", "reference.amplitude": 2e-8, **ov})


LIMITS = SafetyLimits.from_params(P.defaults())     # the table's y_max, omega_max, stop settings


def guard() -> InputGuard:
    return InputGuard.from_limits(LIMITS)


def watchdog(timeout: float = 2 * TS) -> Watchdog:
    return Watchdog(timeout, LIMITS.spindle_stop_omega, LIMITS.spindle_stop_time)


def make_safe(slew=2.0e4, timeout=2 * TS, stop_omega=1.0, stop_time=0.1, safe_voltage=0.0, **ov):
    """The slew limit is the controller's output stage's (safety.slew_rate); guard and watchdog as given."""
    c = Controller(make_params(**{"safety.slew_rate": slew}, **ov))
    sc = SafeController(c, guard(), Watchdog(timeout, stop_omega, stop_time), safe_voltage)
    return sc, c


def good_samples(n, n_bins=N_BINS, amp=20e-9):
    """A plausible stream: theta advancing one bin per sample, y near the tool path."""
    out = []
    for k in range(n):
        theta = (k * TWO_PI / n_bins + 1e-3) % TWO_PI
        y = amp * math.sin(20 * theta) + 2e-7 * math.sin(3 * theta + 0.3)
        out.append((y, theta, TWO_PI / (n_bins * TS), k * NS, k * TS))
    return out


# -- InputGuard ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("sample, reason", [
    ((math.nan, 1.0, W, 10), "y_nan"),
    ((math.inf, 1.0, W, 10), "y_inf"),
    ((-math.inf, 1.0, W, 10), "y_inf"),
    ((2e-3, 1.0, W, 10), "y_range"),
    ((0.0, math.nan, W, 10), "theta_nan"),
    ((0.0, math.inf, W, 10), "theta_inf"),
    ((0.0, TWO_PI, W, 10), "theta_range"),
    ((0.0, -1e-12, W, 10), "theta_range"),
    ((0.0, 1.0, math.nan, 10), "omega_nan"),
    ((0.0, 1.0, math.inf, 10), "omega_inf"),
    ((0.0, 1.0, -0.1, 10), "omega_negative"),
    ((0.0, 1.0, 5000.0, 10), "omega_range"),
    ((0.0, 1.0, W, 10.0), "stamp_invalid"),
    ((0.0, 1.0, W, True), "stamp_invalid"),
    ((0.0, 1.0, W, 5), "stamp_duplicate"),
    ((0.0, 1.0, W, 4), "stamp_backwards"),
])
def test_guard_rejects_and_counts_each_reason(sample, reason):
    g = InputGuard(y_max=1e-3, omega_max=1200.0)
    assert g.check(0.0, 0.0, 0.0, 5)
    assert not g.check(*sample)
    assert g.counts[reason] == 1 and g.last_reason == reason
    assert sum(g.counts.values()) == g.rejected == 1 and g.accepted == 1
    assert g.last_stamp == 5                                    # a rejected sample does not advance it


def test_guard_accepts_edges_of_the_ranges():
    g = InputGuard(y_max=1e-3, omega_max=1200.0)
    assert g.check(1e-3, 0.0, 0.0, 1)
    assert g.check(-1e-3, math.nextafter(TWO_PI, 0.0), 1200.0, 2)
    assert g.check(0.0, 1.0, W, -5 + 10**30)                     # any int, only increasing
    assert g.rejected == 0
    g.reset()
    assert g.check(0.0, 1.0, W, 0) and g.accepted == 1


def test_guard_takes_other_integer_stamps():
    np = pytest.importorskip("numpy")
    g = guard()
    assert g.check(0.0, 1.0, W, np.int64(7)) and g.last_stamp == 7 and type(g.last_stamp) is int
    assert not g.check(0.0, 1.0, W, np.int64(7)) and g.counts["stamp_duplicate"] == 1


# -- Watchdog -------------------------------------------------------------------------------------------
def test_watchdog_waits_for_the_first_sample_then_detects_stale():
    wd = watchdog()
    assert wd.check(100.0) and wd.state == WAITING              # no sample yet: not a fault
    assert wd.sample(0, 0.0, W) and wd.state == OK
    assert wd.check(2 * TS)
    assert not wd.check(2.5 * TS)
    assert wd.state == FAULT and wd.reason.startswith("stale")


def test_watchdog_late_sample_and_stamp_gap():
    wd = watchdog()
    wd.sample(0, 0.0, W)
    assert not wd.sample(NS, 3 * TS, W) and "stale" in wd.reason   # arrived, but too late
    wd = watchdog()
    wd.sample(0, 0.0, W)
    assert not wd.sample(3 * NS, TS, W) and wd.reason.startswith("missing samples")


def test_watchdog_tolerates_one_lost_sample_and_float_clock_rounding():
    wd = watchdog()
    for k in range(0, 200000, 2):                               # every other sample lost: gaps of 2 T
        assert wd.sample(k * NS, k * TS, W), (k, wd.reason)


def test_watchdog_spindle_stop_after_spin_up_only():
    wd = Watchdog(2 * TS, 1.0, 0.01)
    for k in range(300):                                        # not started yet: no fault
        assert wd.sample(k * NS, k * TS, 0.0)
    k0 = 300
    assert wd.sample(k0 * NS, k0 * TS, W)
    ok = True
    k = k0
    while ok:
        k += 1
        ok = wd.sample(k * NS, k * TS, 0.5)
    assert wd.state == FAULT and wd.reason.startswith("spindle stopped")
    assert (k - k0) * TS == pytest.approx(0.01, abs=3 * TS)


def test_watchdog_latches_keeps_the_first_reason_and_resets():
    wd = watchdog()
    wd.sample(0, 0.0, W)
    wd.check(1.0)
    reason = wd.reason
    assert not wd.sample(NS, 1.0 + TS, W)                        # good samples again: still latched
    wd.trip("something else")
    assert wd.reason == reason and wd.trips == 1
    wd.reset()
    assert wd.state == WAITING and not wd.faulted and wd.reason == ""
    assert wd.sample(2 * NS, 5.0, W) and wd.state == OK         # restarts on the next sample


def test_watchdog_clock_backwards_faults():
    wd = watchdog()
    wd.sample(0, 10.0, W)
    assert wd.check(10.0 - TS)                                  # within the tolerance of a timeout
    assert not wd.check(1.0) and wd.reason.startswith("clock went backwards")


def test_watchdog_inf_disables():
    wd = Watchdog(math.inf, 1.0, math.inf)
    wd.sample(0, 0.0, W)
    assert wd.sample(10**15, 1e6, 0.0) and wd.check(1e9)


# -- SafeController, unit ----------------------------------------------------------------------------------
def test_good_stream_is_the_bare_controller():
    sc, _ = make_safe(slew=1e7, samples_per_iteration=N_BINS)
    bare = Controller(make_params(samples_per_iteration=N_BINS))
    for y, th, om, stamp, now in good_samples(400):
        assert sc.step(y, th, om, stamp, now) == bare.step(y, th, om)
    assert sc.controller.ilc.u == bare.ilc.u and sc.controller.ilc.iterations == bare.ilc.iterations >= 2
    assert sc.status()["state"] == OK and sc.status()["rejected"] == 0


def test_rejected_sample_holds_and_is_not_stepped():
    sc, c = make_safe(samples_per_iteration=N_BINS)
    s = good_samples(10)
    for smp in s[:5]:
        u = sc.step(*smp)
    steps, trace = sc.steps, c.ilc.trace()
    assert sc.step(math.nan, s[5][1], s[5][2], s[5][3], s[5][4]) == u
    assert sc.step(1.0, s[5][1], s[5][2], s[5][3], s[5][4]) == u
    assert sc.step(s[5][0], s[5][1], s[5][2], s[4][3], s[5][4]) == u     # duplicate stamp
    assert sc.steps == steps and sc.held == 3
    assert (c.ilc.trace()[1] == trace[1]).all()                         # nothing recorded
    st_ = sc.status()
    assert st_["rejected"] == 3 and st_["rejected_by"]["y_nan"] == 1 and st_["rejected_by"]["y_range"] == 1
    assert st_["rejected_by"]["stamp_duplicate"] == 1 and st_["state"] == OK


def test_fault_ramps_to_safe_voltage_freezes_learning_and_latches():
    sc, c = make_safe(slew=1.0e4, safe_voltage=1.0, samples_per_iteration=N_BINS)
    s = good_samples(250)
    for smp in s[:250]:
        sc.step(*smp)
    c.ilc.load([1e-3] * N_BINS, 5)
    u_ilc, eta = list(c.ilc.u), c.law.eta_hat
    sc.output.reset(-6.0)                                        # the output is somewhere far from safe
    now = s[-1][4]
    outs = []
    for k in range(1, 12):                                       # no samples: tick at the sample rate
        outs.append(sc.tick(now + k * TS))
    assert sc.faulted and sc.status()["state"] == FAULT and "stale" in sc.status()["fault_reason"]
    assert c.learning is False and c.law.adapt is False
    steps = [b - a for a, b in zip([-6.0] + outs, outs)]
    assert max(abs(d) for d in steps) <= 1.0 + 1e-12
    assert outs[-1] == 1.0 and outs[-2] == 1.0                   # reached and stays
    later = [(y, th, om, st + 10**9, now + 1.0 + i * TS) for i, (y, th, om, st, _) in enumerate(s[:150])]
    steps_before = sc.steps
    for smp in later:                                            # samples return: still latched
        assert sc.step(*smp) == 1.0
    assert sc.steps == steps_before
    assert c.ilc.u == u_ilc and c.law.eta_hat == eta and c.ilc.iterations == 5


def test_reset_fault_resumes_and_learning_returns_after_one_boundary():
    sc, c = make_safe(samples_per_iteration=N_BINS)
    s = good_samples(600)
    for smp in s[:150]:
        sc.step(*smp)
    sc.watchdog.trip("test")
    sc.step(*s[150])
    assert c.learning is False
    c.law.eta_hat = 7.0
    iters = c.ilc.iterations
    assert sc.reset_fault() and not sc.reset_fault()
    assert c.law.eta_hat == 7.0                                  # reset_state kept the adapted gain
    b0 = c.boundaries
    k = 151
    while c.boundaries == b0:
        sc.step(*s[k])
        k += 1
        assert c.learning is False or c.boundaries > b0
    assert c.learning is True and c.ilc.iterations == iters      # the partial revolution was not learned
    for smp in s[k:]:
        sc.step(*smp)
    assert c.ilc.iterations > iters                              # full revolutions learn again
    assert sc.status()["learning_resumes_at_boundary"] is None and sc.faults == 1


def test_reset_fault_accepts_a_restarted_clock():
    sc, c = make_safe()
    s = good_samples(300)
    for smp in s[200:]:
        sc.step(*smp)
    for smp in s[:5]:                                          # the simulator restarted at t = 0
        sc.step(*smp)
    assert sc.faulted and sc.status()["rejected_by"]["stamp_backwards"] >= 1
    assert sc.status()["fault_reason"].startswith("clock went backwards")
    sc.reset_fault()
    steps = sc.steps
    for smp in s[5:20]:
        sc.step(*smp)
    assert sc.steps == steps + 15 and sc.status()["state"] == OK


def test_live_limits_reach_the_one_output_stage():
    sc, c = make_safe(slew=1e7)
    sc.apply_live(make_params(**{"u_min": -1.0, "u_max": 2.0, "safety.safe_voltage": 0.5,
                                 "safety.slew_rate": 5e3}))
    assert sc.output is c.output and (c.u_min, c.u_max, c.output.slew_rate) == (-1.0, 2.0, 5e3)
    assert sc.safe_voltage == 0.5
    for smp in good_samples(50):
        assert -1.0 <= sc.step(*smp) <= 2.0


def test_spindle_stop_faults():
    sc, c = make_safe(stop_omega=1.0, stop_time=0.005)
    for k, smp in enumerate(good_samples(200)):
        y, th, om, st_, now = smp
        sc.step(y, th, om if k < 100 else 0.0, st_, now)
    assert sc.faulted and sc.status()["fault_reason"].startswith("spindle stopped")


def test_limiting_holds_the_law_and_informs_the_observer():
    sc, c = make_safe(slew=100.0)                                # 0.01 V per sample
    s = good_samples(50)
    for smp in s:
        u = sc.step(*smp)
        st_ = c.state()
        if st_.limited:
            assert c._hold is True                               # conditional integration: next sample holds
            assert st_.u == u != st_.u_request and c.observer._sent[-1] == u
    assert sc.status()["limited"] == sc.status()["slew_limited"] > 0


def test_non_finite_controller_output_faults_and_holds():
    sc, c = make_safe()
    s = good_samples(20)
    for smp in s[:10]:
        u = sc.step(*smp)
    c.ilc.u = [math.nan] * c.ilc.n                               # a learned signal gone bad: NaN request
    assert sc.step(*s[10]) == u and c.state().limited == NONFINITE
    assert sc.faulted and sc.status()["fault_reason"] == "controller output non-finite"
    assert math.isfinite(sc.step(*s[11]))


def test_tick_holds_without_fault_and_ramps_at_real_time_rate():
    sc, c = make_safe(slew=1.0e4, timeout=1.0)
    s = good_samples(5)
    for smp in s:
        u = sc.step(*smp)
    assert sc.tick(s[-1][4] + 0.5) == u and not sc.faulted
    sc.watchdog.trip("test")
    sc.output.reset(5.0)
    t = s[-1][4] + 0.5
    assert sc.tick(t + TS / 2) == pytest.approx(4.5)             # half a period: half a step
    assert sc.tick(t + TS / 2) == pytest.approx(4.5)             # no time passed: no change
    assert sc.tick(t + 100.0) == pytest.approx(3.5)              # long gap: still one step at most


def test_from_params_reads_the_table_and_the_overrides():
    p = make_params()
    sc = SafeController.from_params(p)
    assert sc.watchdog_timeout == pytest.approx(2 * p["sample_time"])
    assert sc.output.slew_rate == 2.0e4 and sc.safe_voltage == 0.0
    q = make_params(**{"safety.safe_voltage": 1.5, "safety.slew_rate": 5e3, "safety.watchdog_timeout": 1e-3,
                       "safety.spindle_stop_omega": 2.0, "safety.spindle_stop_time": 0.2, "safety.y_max": 1e-4,
                       "safety.omega_max": 100.0})
    sc = SafeController.from_params(q)
    assert (sc.safe_voltage, sc.output.slew_rate, sc.watchdog_timeout) == (1.5, 5e3, 1e-3)
    assert (sc.watchdog.stop_omega, sc.watchdog.stop_time_s) == (2.0, 0.2)
    assert (sc.guard.y_max, sc.guard.omega_max) == (1e-4, 100.0)


# -- SafeController, properties -------------------------------------------------------------------------------
finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]))
valid_y = st.floats(-60e-6, 60e-6)
y_values = st.one_of(valid_y, valid_y, valid_y, st.floats(-2e-3, 2e-3), finite_or_not)
# theta mostly advances like a spindle (1-3 bins per sample), else anything
advance = st.tuples(st.just("adv"), st.sampled_from([1, 1, 2, 3]).map(lambda b: b * TWO_PI / N_BINS))
theta_values = st.one_of(advance, advance, advance, advance,
                         st.tuples(st.just("abs"), st.one_of(st.floats(0.0, TWO_PI, exclude_max=True),
                                                             st.floats(-10.0, 10.0), finite_or_not)))
valid_omega = st.floats(5.0, 200.0)
omega_values = st.one_of(valid_omega, valid_omega, valid_omega, st.floats(-10.0, 2000.0), finite_or_not)
stamp_steps = st.one_of(st.just(NS), st.just(NS), st.just(NS), st.just(2 * NS), st.just(0),
                        st.integers(-3 * NS, 5 * NS))
dt_values = st.sampled_from([TS] * 8 + [2 * TS, 0.0, 5 * TS, 0.5 * TS])
sample_event = st.tuples(st.just("sample"), y_values, theta_values, omega_values, stamp_steps, dt_values,
                         st.sampled_from([False] * 9 + [True]))
# a stretch of a clean stream (so that iterations complete and learn), of plausible or extreme amplitude
run_event = st.tuples(st.just("run"), st.integers(1, 120), st.sampled_from([20e-6, 50e-6, 1e-3]),
                      st.sampled_from([1, 2]))
event = st.one_of(*[sample_event] * 8, run_event, run_event, st.tuples(st.just("tick"), dt_values),
                  st.tuples(st.just("reset")))

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@settings(max_examples=150, **SETTINGS)
@given(st.lists(event, min_size=1, max_size=80), st.sampled_from([2 * TS, 5 * TS]),
       st.floats(10.0, 1e5))
def test_any_input_gives_bounded_slew_limited_finite_output_and_finite_learning(events, timeout, slew):
    sc, c = make_safe(slew=slew, timeout=timeout, stop_time=3 * TS, samples_per_iteration=N_BINS)
    du = slew * TS * (1 + 1e-12) + 1e-15
    eta_max = c.law.eta_max
    prev, stamp, now, theta = sc.u, 0, 0.0, 0.0
    expanded = []
    for ev in events:
        if ev[0] == "run":
            _, n, amp, bins = ev
            dth = bins * TWO_PI / N_BINS
            expanded += [("sample", amp * math.sin(20 * k * dth), ("adv", dth), dth / TS, NS, TS, False)
                         for k in range(1, n + 1)]
        else:
            expanded.append(ev)
    for ev in expanded:
        u_ilc, eta, rejected = list(c.ilc.u), c.law.eta_hat, sc.guard.rejected
        if ev[0] == "sample":
            _, y, (mode, th), omega, dstamp, dt, float_stamp = ev
            theta = (theta + th) % TWO_PI if mode == "adv" else th
            stamp += dstamp
            now += dt
            u = sc.step(y, theta, omega, float(stamp) if float_stamp else stamp, now)
            if sc.guard.rejected > rejected:                      # rejected: nothing learned ...
                assert c.ilc.u == u_ilc and c.law.eta_hat == eta
                if not sc.faulted:
                    assert u == prev                              # ... and the output held
            if mode == "abs" and not (isinstance(th, float) and 0.0 <= th < TWO_PI):
                theta = 0.0
        elif ev[0] == "tick":
            now += ev[1]
            u = sc.tick(now)
            assert c.ilc.u == u_ilc and c.law.eta_hat == eta
        else:
            sc.reset_fault()
            u = sc.u
            assert c.ilc.u == u_ilc and c.law.eta_hat == eta
        assert u == u and c.u_min <= u <= c.u_max
        assert abs(u - prev) <= du
        assert all(math.isfinite(v) for v in c.ilc.u)
        assert math.isfinite(c.law.eta_hat) and 0.0 <= c.law.eta_hat <= eta_max
        prev = u
    st_ = sc.status()
    assert st_["accepted"] + st_["rejected"] == sum(1 for e in expanded if e[0] == "sample")


def bad_sample(kind, value, good, last_stamp):
    y, th, om, stamp, now = good
    if kind == "y":
        return value, th, om, stamp, now
    if kind == "theta":
        return y, value, om, stamp, now
    if kind == "omega":
        return y, th, value, stamp, now
    return y, th, om, last_stamp - int(value), now              # duplicate or older than the last good one


bad_values = {
    "y": st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(1.0001e-3, 1e300),
                   st.floats(-1e300, -1.0001e-3)),
    "theta": st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, TWO_PI]), st.floats(TWO_PI, 1e300),
                       st.floats(-1e300, -1e-300)),
    "omega": st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(1200.001, 1e300),
                       st.floats(-1e300, -1e-300)),
    "stamp": st.floats(0.0, 5.0 * NS),
}
insertion = st.sampled_from(sorted(bad_values)).flatmap(
    lambda kind: st.tuples(st.integers(0, 399), st.just(kind), bad_values[kind]))


@settings(max_examples=40, **SETTINGS)
@given(st.lists(insertion, min_size=1, max_size=60))
def test_rejected_samples_change_nothing_compared_with_the_good_stream_alone(insertions):
    good = good_samples(400)
    # watchdog effectively off: the comparison is about what the rejected samples do, not time-outs
    mixed_sc, mixed_c = make_safe(timeout=math.inf, stop_time=math.inf, samples_per_iteration=N_BINS)
    clean_sc, clean_c = make_safe(timeout=math.inf, stop_time=math.inf, samples_per_iteration=N_BINS)
    before = {}
    for pos, kind, value in insertions:
        before.setdefault(pos, []).append((kind, value))
    last_stamp = None
    for k, smp in enumerate(good):
        for kind, value in before.get(k, ()):
            if kind == "stamp" and last_stamp is None:         # nothing accepted yet: any stamp is new
                kind, value = "y", math.nan
            held = mixed_sc.u
            assert mixed_sc.step(*bad_sample(kind, value, smp, last_stamp)) == held
        assert mixed_sc.step(*smp) == clean_sc.step(*smp)
        last_stamp = smp[3]
    assert mixed_sc.guard.rejected == len(insertions) and mixed_sc.guard.accepted == len(good)
    assert mixed_c.ilc.iterations == clean_c.ilc.iterations >= 2       # it did learn, identically
    assert mixed_c.ilc.u == clean_c.ilc.u
    assert mixed_c.law.eta_hat == clean_c.law.eta_hat
    assert mixed_sc.steps == clean_sc.steps == len(good)


def test_lost_samples_pause_learning_for_the_iteration():
    """A gap in the stamps (samples lost or rejected in their slot) is a transient, not the plant: not learned."""
    sc_gap, c_gap = make_safe(slew=1e7, timeout=1.0, samples_per_iteration=N_BINS)
    sc_ok, c_ok = make_safe(slew=1e7, timeout=1.0, samples_per_iteration=N_BINS)
    good = good_samples(600)
    for k, smp in enumerate(good):
        sc_ok.step(*smp)
        if not 150 <= k < 155:                    # five samples lost in iteration 2
            sc_gap.step(*smp)
    assert c_gap.ilc.iterations < c_ok.ilc.iterations
    assert c_gap.learning                         # and learning came back after the next boundary


def _safe_with_alarms(**ov):
    p = make_params(**{"safety.slew_rate": 1e7, "safety.following_error_max": 0.0,
                       "safety.saturation_fraction": 0.0, **ov})
    c = Controller(p)
    limits = SafetyLimits.from_params(p)
    return SafeController(c, InputGuard.from_limits(limits), Watchdog(1.0, 1.0, 0.1), 0.0, limits), c


@pytest.mark.parametrize("lost, short", [(1, True), (2, True), (3, False)])
def test_a_short_gap_is_coasted_through_and_a_longer_one_re_enters(lost, short):
    """Issue 12: a free-running drive skips the sample(s) it latched while the controller was late (1-2 here):
    the law goes on, the samples count as not the law's; a longer gap re-enters and pauses learning."""
    ov = {"safety.short_gap": 2, "ilc.max_bad_fraction": 1.0, "safety.stamp_window": 1e-3,   # (cell.ros_args)
          "safety.watchdog_timeout": 0.05}
    sc, c = _safe_with_alarms(samples_per_iteration=N_BINS, **ov)
    ref, c_ref = _safe_with_alarms(samples_per_iteration=N_BINS, **ov)
    for k, smp in enumerate(good_samples(600)):
        ref.step(*smp)
        if not 150 <= k < 150 + lost:
            sc.step(*smp)
            if k == 150 + lost:
                marks = c.it_late
    assert (sc.short_gaps, sc.reentries) == ((1, 0) if short else (0, 1))
    if short:
        assert marks == lost and c.learning and c.ilc.iterations == c_ref.ilc.iterations   # learned, marked
    else:
        assert c.ilc.iterations < c_ref.ilc.iterations


def test_a_clamped_sample_is_not_learned_from():
    # without the re-entry (reentry.blend_time 0) the law keeps asking for more than the clamp
    p = make_params(samples_per_iteration=N_BINS, u_max=0.01, **{"reentry.blend_time": 0.0})
    c = Controller(p)
    for y, th, om, _, _ in good_samples(50):
        c.step(y - 1e-6, th, om)                  # 1 um too short: the law asks for more than 0.01 V
    assert c.state().limited == CLAMP and c._hold and not any(c.ilc.trace()[1])
    # with it, the limited sample re-bases the reference (the law then asks for what is held), and the
    # iteration is not learned from at all
    c = Controller(make_params(samples_per_iteration=N_BINS, u_max=0.01))
    for y, th, om, _, _ in good_samples(50):
        c.step(y - 1e-6, th, om)
    assert c.rebases >= 1 and c._tainted and not any(c.ilc.trace()[1])
