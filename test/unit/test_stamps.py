"""Stamps and sources: one implausible message is rejected, counted, never "now"; a real restart is followed.

Issue 10, item 2: a spindle message stamped +1000 s poisoned the phase tracker for good; one encoder sample
stamped +-1 s latched "clock went backwards" / "stale" through the watchdog; fakes 3 ms ahead were accepted and
the real samples then rejected as out of order.
"""
import math

import pytest

from fts_control.core import params as P
from fts_control.core.config import SafetyLimits
from fts_control.core.guard import InputGuard, JumpFollower, SourceFilter, StampFilter
from fts_control.core.safety import SafeController
from fts_control.core.spindle_phase import ACCEPTED, FOLLOWED, REJECTED, PhaseTracker
from fts_control.core.watchdog import Watchdog

TWO_PI = 2.0 * math.pi
NS = 100_000                        # one sample, ns
TS = 1e-4
W = 4.0 * math.pi
DEFAULTS = P.defaults()
WINDOW = round(DEFAULTS["safety.stamp_window"] * 1e9)
FOLLOW = DEFAULTS["safety.stamp_follow"]


def guard() -> InputGuard:
    return InputGuard.from_limits(SafetyLimits.from_params(DEFAULTS))


def sample(k: int, stamp: int | None = None):
    """A valid sample k (y, theta, omega, stamp)."""
    return 1e-8, (k * 0.001) % TWO_PI, W, k * NS if stamp is None else stamp


# -- the bound and its defaults --------------------------------------------------------------------------------
def test_defaults_fit_lockstep_and_the_watchdog():
    assert WINDOW == 2 * NS == round(DEFAULTS["safety.watchdog_timeout"] * 1e9)    # one lost sample is on the stream
    assert FOLLOW == 10
    with pytest.raises(P.ParameterError, match="safety.stamp_window"):
        P.load("nominal", overrides={"safety.stamp_window": 5e-4})                  # above the watchdog timeout
    with pytest.raises(P.ParameterError, match="sample_time"):
        P.load("nominal", overrides={"safety.stamp_window": 5e-5})
    assert P.load("nominal", overrides={"safety.stamp_window": 5e-4, "safety.watchdog_timeout": 0.05})


# -- JumpFollower / StampFilter --------------------------------------------------------------------------------
def test_jump_follower_needs_a_consistent_run():
    j = JumpFollower(2, 3)
    assert not j.offer(100) and not j.offer(101) and j.count == 2
    assert not j.offer(101) and j.count == 2                  # a copy neither grows nor breaks the run
    assert not j.offer(500) and j.count == 1                  # not consistent with the run: a new one
    assert not j.offer(502) and j.offer(503) and j.followed == 1 and j.count == 0
    with pytest.raises(ValueError):
        JumpFollower(0, 3)


def test_stamp_filter_counts_by_reason_and_follows_a_restart():
    f = StampFilter(2 * NS, 3)
    assert f.check(10 * NS) == StampFilter.ACCEPTED
    assert f.check(10 * NS) == StampFilter.REJECTED and f.counts["stamp_duplicate"] == 1
    assert f.check(10**13) == StampFilter.REJECTED and f.counts["stamp_ahead"] == 1
    assert f.check(11 * NS) == StampFilter.ACCEPTED           # the stream goes on
    assert [f.check(k * NS) for k in range(3)] == [StampFilter.REJECTED] * 2 + [StampFilter.FOLLOWED]
    assert f.counts["stamp_backwards"] == 2 and f.newest == 2 * NS and f.check(3 * NS) == StampFilter.ACCEPTED


# -- InputGuard ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("offset, reason", [(10**12, "stamp_ahead"), (10**9, "stamp_ahead"),
                                            (-10**9, "stamp_backwards"), (30 * NS, "stamp_ahead")])
def test_one_implausible_stamp_is_rejected_and_the_stream_goes_on(offset, reason):
    g = guard()
    for k in range(100):
        assert g.check(*sample(k))
    assert not g.check(*sample(100, 99 * NS + offset))        # +1000 s, +1 s, -1 s, 3 ms ahead
    assert g.counts[reason] == 1 and g.last_stamp == 99 * NS
    assert all(g.check(*sample(k)) for k in range(100, 200))  # the real samples are not "out of order"
    assert g.rejected == 1


def test_fakes_3_ms_ahead_never_take_the_stream():
    g = guard()
    for k in range(50):
        assert g.check(*sample(k))
        assert not g.check(*sample(k, (k + 30) * NS))         # a fake after every real sample
    assert g.accepted == 50 and g.counts["stamp_ahead"] == 50 and g.jumps.followed == 0


def test_a_restarted_stream_is_followed_after_follow_samples():
    g = guard()
    for k in range(1000, 1100):
        assert g.check(*sample(k))
    got = [g.check(*sample(k)) for k in range(FOLLOW + 5)]    # the simulator restarted at t = 0
    assert got == [False] * (FOLLOW - 1) + [True] * 6
    assert g.counts["stamp_backwards"] == FOLLOW - 1 and g.jumps.followed == 1


def test_a_real_gap_is_followed_and_samples_without_phase_do_not_count():
    g = guard()
    for k in range(10):
        g.check(*sample(k))
    y, th, om, _ = sample(0)
    for k in range(1000, 1000 + 3 * FOLLOW):                   # after the gap: no phase yet
        assert not g.check(y, math.nan, om, k * NS)
    assert g.jumps.followed == 0                               # a sample without phase is no evidence
    got = [g.check(*sample(k)) for k in range(2000, 2000 + FOLLOW)]
    assert got[-1] and not any(got[:-1]) and g.last_stamp == (2000 + FOLLOW - 1) * NS


def test_the_own_content_comes_before_the_phase_in_the_reasons():
    g = guard()
    g.check(*sample(0))
    assert not g.check(1e-8, math.nan, W, 10**12) and g.last_reason == "stamp_ahead"   # no phase that far off
    assert not g.check(math.nan, 1.0, W, 10**12) and g.last_reason == "y_nan"
    assert not g.check(1e-8, math.nan, W, NS) and g.last_reason == "theta_nan"


def test_plausible_is_the_stream_check_alone():
    g = guard()
    assert g.plausible(10**15)                                 # nothing accepted yet: anything
    g.check(*sample(5))
    assert g.plausible(6 * NS) and g.plausible(7 * NS)
    assert not g.plausible(8 * NS) and not g.plausible(5 * NS) and not g.plausible(4 * NS)


# -- the watchdog: a rejected sample's stamp is not "now" ----------------------------------------------------
def safe(time_base="stamp", timeout=2 * TS):
    # a flat tool path and samples on it: no following error, no saturation, only the stamps matter
    p = P.load("nominal", overrides={"law": "asmc", "safety.time_base": time_base, "reference.amplitude": 0.0,
                                     "safety.watchdog_timeout": timeout})
    return SafeController.from_params(p)


def run(sc, ks, theta=None):
    for k in ks:
        y, th, om, st = sample(k)
        sc.step(y, th if theta is None else theta, om, st, st * 1e-9)


@pytest.mark.parametrize("offset", [10**9, -10**9, 10**12, 30 * NS])
def test_one_sample_stamped_off_latches_nothing(offset):
    sc = safe()
    run(sc, range(200))
    y, th, om, _ = sample(200)
    t = 199 * NS + offset
    sc.step(y, th, om, t, t * 1e-9)                          # the node's "now" in time base stamp
    run(sc, range(200, 400))
    st = sc.status()
    assert not sc.faulted and st["state"] == "OK", st["fault_reason"]
    assert st["rejected"] == 1 and sc.watchdog.untrusted == 1


def test_rejected_samples_that_go_on_from_the_stream_still_go_stale():
    sc = safe()
    run(sc, range(100))
    run(sc, range(100, 104), theta=math.nan)                  # no phase: rejected, but the clock is theirs
    assert sc.faulted and sc.fault_reason.startswith("stale")


def test_a_long_run_of_bad_samples_after_a_real_gap_is_stale_too():
    sc = safe(timeout=0.05)                                    # the campaign's timeout
    run(sc, range(100))
    run(sc, range(2000, 2000 + FOLLOW + 1), theta=math.nan)   # 190 ms later, all without phase
    assert sc.faulted and sc.fault_reason.startswith("stale")


def test_a_restarted_simulator_is_followed_and_reported():
    sc = safe()
    run(sc, range(1000, 1100))
    run(sc, range(FOLLOW + 10))                               # stamps back to 0, then on consistently
    assert sc.faulted and sc.fault_reason.startswith("clock went backwards")
    assert sc.reset_fault()
    steps = sc.steps
    run(sc, range(FOLLOW + 10, FOLLOW + 30))
    assert sc.steps == steps + 20 and not sc.faulted


def test_lost_samples_beyond_the_window_still_latch_missing():
    sc = safe()
    run(sc, range(100))
    run(sc, range(150, 150 + FOLLOW))                         # 50 samples lost upstream: followed, then judged
    assert sc.faulted and sc.fault_reason.startswith("missing samples")


def test_the_wall_clock_is_always_the_time():
    wd = Watchdog.from_limits(SafetyLimits.from_params({**DEFAULTS, "safety.time_base": "wall"}))
    assert wd.now_window_s == math.inf
    wd.sample(0, 100.0, W)
    assert not wd.check(200.0) and wd.reason.startswith("stale")


def test_watchdog_follows_a_clock_only_on_a_consistent_run():
    wd = Watchdog(2 * TS, 1.0, 0.1, now_window_s=2 * TS, follow=3)
    wd.sample(0, 0.0, W)
    assert wd.check(1000.0) and wd.untrusted == 1              # one far-off time: no verdict
    assert wd.check(TS) and not wd.faulted                     # on the stream again
    assert wd.check(-5.0) and wd.check(-5.0 + TS) and wd.untrusted == 3
    assert not wd.check(-5.0 + 2 * TS) and wd.reason.startswith("clock went backwards")


# -- the spindle phase ------------------------------------------------------------------------------------------
PHASE = 50 * NS                     # the simulator's 200 Hz


def phase(k):
    return (W * k * PHASE * 1e-9) % TWO_PI, W, k * PHASE


def tracker():
    return PhaseTracker(window_ns=round(DEFAULTS["max_extrapolation"] * 1e9), follow=FOLLOW)


def test_one_phase_message_stamped_plus_1000_s_poisons_nothing():
    tr = tracker()
    for k in range(20):
        assert tr.update(*phase(k)) == ACCEPTED
    assert tr.update(1.0, W, 19 * PHASE + 10**12) == REJECTED and tr.rejected_jump == 1
    assert tr.newest_ns == 19 * PHASE
    for k in range(20, 40):
        assert tr.update(*phase(k)) == ACCEPTED
    assert tr.select(39 * PHASE + 10 * NS)
    th, w, t = phase(39)
    assert tr.at(39 * PHASE + 10 * NS) == pytest.approx((th + W * 10 * NS * 1e-9) % TWO_PI, abs=1e-12)


def test_copies_are_old_and_a_restart_is_followed_with_its_history():
    tr = tracker()
    for k in range(1000, 1020):
        tr.update(*phase(k))
    assert tr.update(*phase(1019)) == REJECTED and tr.update(*phase(1018)) == REJECTED and tr.rejected_old == 2
    got = [tr.update(*phase(k)) for k in range(FOLLOW)]      # the simulator restarted at 0
    assert got == [REJECTED] * (FOLLOW - 1) + [FOLLOWED] and tr.followed == 1
    assert tr.newest_ns == (FOLLOW - 1) * PHASE
    assert tr.select(0) and tr.t_ns == 0                      # the whole run is there, the old stream is not
    assert tr.update(*phase(FOLLOW)) == ACCEPTED


def test_a_forward_jump_is_followed_after_a_run_and_keeps_the_past():
    tr = tracker()
    for k in range(10):
        tr.update(*phase(k))
    got = [tr.update(*phase(k)) for k in range(1000, 1000 + FOLLOW)]
    assert got[-1] == FOLLOWED and tr.newest_ns == (1000 + FOLLOW - 1) * PHASE
    assert tr.select(5 * PHASE) and tr.t_ns == 5 * PHASE        # a lagging reader still finds its message


def test_peek_changes_nothing():
    tr = tracker()
    for k in range(10):
        tr.update(*phase(k))
    before = list(tr._hist)
    th = tr.peek(9 * PHASE + 3 * NS, 10**7)
    assert th == pytest.approx((phase(9)[0] + W * 3 * NS * 1e-9) % TWO_PI)
    assert tr.peek(10**13, 10**7) is None and tr.peek(-1, 10**7) is None
    assert list(tr._hist) == before


def test_the_default_tracker_takes_any_newer_message():
    tr = PhaseTracker()
    tr.update(*phase(0))
    assert tr.update(0.0, W, 10**15) == ACCEPTED             # without a window: as before
    assert tr.update(*phase(1)) == REJECTED


# -- the source ---------------------------------------------------------------------------------------------------
class Graph:
    def __init__(self, *gids):
        self.gids, self.calls = set(gids), 0

    def __call__(self):
        self.calls += 1
        return set(self.gids)


def test_learned_drive_only_and_a_new_one_once_it_left():
    graph, clock = Graph(1, 2), [0.0]
    f = SourceFilter("learn", graph, period=0.5, clock=lambda: clock[0])
    assert f.allows(7) and f.pending                            # nothing learned: every sample passes
    f.learn(1)
    assert f.allows(1) and not f.pending and f.known == (1,)
    assert not f.allows(2) and not f.allows(2) and f.rejected == 2 and graph.calls == 1    # at most once a period
    graph.gids = {2}                                            # the drive restarted: a new GID
    assert not f.allows(2)                                      # not looked up again yet
    clock[0] = 1.0
    assert f.allows(2) and f.pending and f.relearned == 1
    f.learn(2)
    assert f.allows(2) and not f.allows(1)


def test_node_mode_takes_the_drive_nodes_publishers():
    graph, clock = Graph(5), [0.0]
    f = SourceFilter("node", graph, period=0.5, clock=lambda: clock[0])
    assert not f.pending and f.allows(5) and not f.allows(6)
    clock[0] = 1.0
    graph.gids = {6}
    assert f.allows(6) and not f.allows(5)
    with pytest.raises(ValueError):
        SourceFilter("any", graph)


# -- item 3: the safety limits are not live -------------------------------------------------------------------
SAFETY_LIMITS = ("u_min", "u_max", "safety.safe_voltage", "safety.slew_rate", "safety.watchdog_timeout",
                 "safety.spindle_stop_omega", "safety.spindle_stop_time", "safety.y_max", "safety.omega_max",
                 "safety.stamp_window", "safety.stamp_follow", "safety.source_check", "safety.time_base")


def test_no_safety_limit_is_live():
    assert not any(P.SPEC_BY_NAME[n].live for n in SAFETY_LIMITS)
    assert not [s.name for s in P.SPECS if s.name.startswith("safety.") and s.live]   # nor any added later
    live = {s.name for s in P.SPECS if s.live}
    assert all(n.split(".")[0] in ("pid", "smc", "asmc", "ilc") for n in live - {"persistence.save_period",
                                                                                "spindle.rpm"}), live


def test_a_burst_of_bad_samples_is_no_gap():
    g = guard()
    for k in range(10):
        assert g.check(*sample(k))
    y, th, om, _ = sample(0)
    for k in range(10, 210):                                    # 200 samples of NaN, then the stream goes on
        assert not g.check(math.nan, th, om, k * NS)
    assert g.check(*sample(210)) and g.counts["y_nan"] == 200 and g.counts["stamp_ahead"] == 0
    assert not g.check(math.nan, th, om, 240 * NS) and g.last_reason == "y_nan"
    assert not g.check(*sample(241)) and g.last_reason == "stamp_ahead"    # only the stream's own stamps move it
