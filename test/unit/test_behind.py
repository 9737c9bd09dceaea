"""The behind guard (core/behind.py) and the loop it keeps stable, replayed on a virtual clock (fts_sim/replay.py)."""
import math

import pytest

from fts_control.core import params as P
from fts_control.core.behind import ENTER, EXIT, BehindGuard
from fts_control.core.config import BehindConfig
from fts_control.core.safety import SafeController
from fts_control.ros.realtime import trust_drive_stamps
from fts_sim.replay import LatchReplay

#: as the free-running cell sets them (fts_control/ros/cell.py): the wall-clock watchdog a host can keep
FREE = {"safety.time_base": "wall", "safety.watchdog_timeout": 0.05, "safety.stamp_window": 0.001}
TS = 1e-4
K_STALL = 11350             # in iteration 3 (of 5 000 samples), after two learned revolutions


def guard(**kw) -> BehindGuard:
    """The guard on the table's values, ``kw`` overriding ``timing.behind_<name>``."""
    p = P.load("nominal", overrides={f"timing.behind_{k}": v for k, v in kw.items()})
    return BehindGuard(BehindConfig.from_params(p))


def test_the_guard_counts_slots_in_its_window_and_lowers_only_with_a_large_error():
    g = guard(window=100, missed=10, error=1e-6, gain_scale=0.5, hold=5)
    g.gap(6)
    for _ in range(3):
        g.late()
    assert g.missed == 9 and not g.behind
    assert g.seen(5e-6) is None               # 9 of 10: not behind, whatever the error
    g.late()
    assert g.behind
    assert g.seen(0.5e-6) is None             # behind but tracking: the gains stay
    assert g.seen(2e-6) is ENTER and g.lowered and g.episodes == 1
    for _ in range(4):
        assert g.seen(0.0) is None
    g.late()                                  # a late command restarts the hold
    for _ in range(4):
        assert g.seen(0.0) is None
    assert g.seen(0.0) is EXIT and not g.lowered and g.samples_lowered == 9   # (from the sample after ENTER)
    for _ in range(100):                      # the window forgets
        g.seen(0.0)
    assert g.missed == 0 and not g.behind


def test_the_guard_is_off_at_scale_one_and_checks_its_limits():
    g = guard(gain_scale=1.0)
    g.gap(1000)
    assert not g.behind and g.seen(1.0) is None
    for name, bad in (("window", 0), ("missed", 0), ("error", 0.0), ("gain_scale", 0.0), ("gain_scale", 1.5),
                      ("hold", 0)):
        with pytest.raises(P.ParameterError, match=f"timing.behind_{name}"):
            guard(**{name: bad})


def replay(cost, iterations=4, **over):
    p = P.load("nominal", overrides={**FREE, **over})
    safe = SafeController.from_params(p)
    trust_drive_stamps(safe)
    r = LatchReplay(p, safe, cost)
    r.run(iterations * int(p["samples_per_iteration"]))
    return r


def stall_then_slow(stall_s, slow_s, n_slow, base_s=40e-6):
    """One service of ``stall_s`` at K_STALL, then services of ``slow_s`` for ``n_slow`` samples after it."""
    def cost(k):
        if k == K_STALL:
            return stall_s
        if K_STALL < k <= K_STALL + n_slow:
            return slow_s
        return base_s
    return cost


@pytest.mark.parametrize("slow_us", [120, 190, 250])
def test_a_stall_then_slow_services_no_longer_end_in_a_following_error_fault(slow_us):
    """2026-12-24, the composed real-time loop: a 2.6 ms stall, then the controller saw every second sample; 26
    samples after the re-entry the following error passed 25 um.  Replayed: neither faults now (a limited sample
    within the re-entry's blend is judged against the way back, test below), but with the full gains (the guard
    off) the stall's revolution is off by 1.9-3.0 um rms and the tool 6.7-15 um off its way back; with the
    defaults 0.8-1.2 um, and the next revolution is back at its figure."""
    cost = stall_then_slow(2.6e-3, slow_us * 1e-6, 80)
    off = replay(cost, **{"timing.behind_gain_scale": 1.0})
    on = replay(cost)
    assert on.first_fault is None and off.first_fault is None, (on.first_fault, off.first_fault)
    ctrl = on.safe.controller
    assert ctrl.behind.episodes >= 1 and not ctrl.behind.lowered
    assert ctrl.law.gains == ctrl._base_gains             # the gains came back as configured
    e, e_off = on.e_rms(), off.e_rms()
    assert e[2] < 1.5e-6 and e[3] < 10e-9 and e_off[2] > 1.5 * e[2], ([x * 1e9 for x in e], [x * 1e9 for x in e_off])


def test_a_limited_sample_within_a_reentry_is_judged_against_the_way_back():
    """2026-12-24 (fifth session), free-running beside a noisy host: a 5 ms stall at an index, the re-entry 15 um off
    the path, a 1.2 ms stall 41 samples later; the second re-entry's blend met the slew limit, and the limited
    sample's re-base judged the following error against the path itself: 25.0 um, a fault on the re-entry's own
    offset.  Replayed: the limited samples of a re-entry re-base as part of it, no fault, the next revolution back
    at its figure; a limit cycle is still the saturation watchdog's (the sustained case above)."""
    second = []

    def cost(k):
        if k == 10000:
            return 5e-3
        if k > 10040 and not second:      # the first sample handed over 4 ms after the first stall's end
            second.append(k)
            return 1.2e-3
        return 40e-6
    r = replay(cost)
    assert r.first_fault is None, r.first_fault
    ctrl = r.safe.controller
    assert ctrl.reentries == 2 and ctrl.rebases > 0 and r.safe.max_following_error < 25e-6
    e = r.e_rms()
    assert e[2] < 3e-6 and e[3] < 10e-9, [x * 1e9 for x in e]


def test_a_drive_handing_over_every_second_sample_keeps_the_loop_stable():
    """No stall: 400 services of 190 us (the controller sees every second sample, its commands a latch late)."""
    def cost(k):
        return 190e-6 if K_STALL <= k < K_STALL + 800 else 40e-6
    off = replay(cost, **{"timing.behind_gain_scale": 1.0})
    assert off.first_fault is not None
    on = replay(cost)
    assert on.first_fault is None, on.first_fault
    e = on.e_rms()
    assert e[2] < 1e-6 and e[3] < 10e-9, [x * 1e9 for x in e]


def test_scattered_late_services_change_nothing():
    """Late services one at a time (0.4 % of them 250 us: one or two latches missed each, as on a quiet host) never
    make the controller behind: bit for bit the numbers of the guard off."""
    import random
    rng = random.Random(3)
    plan = [250e-6 if rng.random() < 0.004 else 40e-6 for _ in range(12000)]
    def cost(k):
        return plan[k] if k < len(plan) else 40e-6
    on, off = replay(cost, iterations=2), replay(cost, iterations=2, **{"timing.behind_gain_scale": 1.0})
    assert on.missing > 20 and on.safe.controller.behind.episodes == 0
    assert on.e_rms() == off.e_rms()
    assert all(math.isfinite(x) for x in on.e_rms())


def test_eta_hat_comes_back_as_it_was_when_the_episode_began():
    p = P.load("nominal", overrides=FREE)
    safe = SafeController.from_params(p)
    ctrl = safe.controller
    eta0 = ctrl.law.eta_hat = 4.0
    ctrl._enter_behind()
    assert ctrl.law.eta_max == pytest.approx(0.5 * ctrl._base_gains.eta_max) and ctrl.law.eta_hat <= ctrl.law.eta_max
    assert ctrl.law.k_n == pytest.approx(0.5 * ctrl._base_gains.k_n)
    assert ctrl.law.lambda2 == pytest.approx(0.25 * ctrl._base_gains.lambda2)
    ctrl._leave_behind()
    assert ctrl.law.gains == ctrl._base_gains and ctrl.law.eta_hat == eta0


def test_samples_the_guard_rejected_are_not_slots_gone_by():
    """A peer's burst of garbage (NaN samples: rejected, the output held) is not the controller being late; slots
    that never reached it (a drive that went on without it) are.  The fault campaign's bad-input case had five
    episodes before this rule."""
    def feed(skip_nan, skip_unseen):
        p = P.load("nominal", overrides=FREE)
        safe = SafeController.from_params(p)
        trust_drive_stamps(safe)
        from fts_sim.plant import FtsPlant
        plant = FtsPlant(p)
        for k in range(230):                  # (the window, 100 samples, still holds the gap)
            y = plant.measure()
            sp = plant.spindle
            if 200 <= k < 200 + skip_unseen:
                u = safe.u                    # never handed over: the drive latched it without this controller
            else:
                if 200 <= k < 200 + skip_nan:
                    y = float("nan")
                u = safe.step(y, sp.theta, sp.omega, k * 100_000, k * TS)
            plant.apply(u)
        return safe
    assert feed(15, 0).controller.behind.missed == 0
    unseen = feed(0, 15)
    assert unseen.controller.behind.missed == 15 and unseen.short_gaps == 0 and unseen.reentries == 1
