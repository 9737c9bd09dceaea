"""Issue 12, the maths and bookkeeping of real time: the split ILC update, per-sample marks, timing figures."""
from __future__ import annotations

import math
from array import array

import numpy as np
import pytest

from fts_control.core import params as P
from fts_control.core.closed_loop import ClosedLoop
from fts_control.core.config import IlcGains
from fts_control.core.controller import Controller
from fts_control.core.ilc import IlcMemory
from fts_control.ros import realtime_timing as rt

pytestmark = pytest.mark.unit

N = 400
TS = 1e-4


def _memory(seed: int = 3) -> IlcMemory:
    p = P.load("nominal")
    mem = IlcMemory(N, TS, IlcGains.from_params(p))
    rng = np.random.default_rng(seed)
    mem.load(rng.normal(0, 1e-3, N), 4)
    for j in range(N):
        if j % 37:                       # some bins unseen: the interpolation runs too
            mem.record(j, float(rng.normal(0, 1e-8)))
    return mem


def test_update_equals_commit_of_compute_of_the_taken_trace():
    a, b = _memory(), _memory()
    assert a.update() is True
    taken = b.take_trace()
    assert not any(b._seen)              # the memory started a fresh trace
    new = b.compute(taken)
    assert b.iterations == 4             # compute changed nothing
    assert b.commit(new) is True
    assert a.u == b.u and a.iterations == b.iterations == 5


def test_compute_of_an_unusable_trace_is_none_and_commits_nothing():
    mem = _memory()
    mem.clear_trace()
    mem.record(0, 1e-9)                  # fewer than half the bins
    u0 = list(mem.u)
    assert mem.compute(mem.take_trace()) is None
    assert mem.commit(None) is False and mem.u == u0 and mem.iterations == 4


def _loop(defer: list | None = None, late_at=(), **over):
    """The offline closed loop (plant + controller); ``late_at``: samples whose command is marked late."""
    p = P.load("nominal", overrides={"law": "ilc_asmc", **over})
    ctl = Controller(p)
    if defer is not None:
        ctl.defer = defer.append
    late = set(late_at)

    def hook(s, c) -> None:
        if s.k in late:
            c.mark_late()
    return ClosedLoop(p, ctl), hook


def _samples(loop, hook, n: int) -> None:
    for _ in loop.run(10**6, on_sample=hook, max_samples=n):
        pass


def test_an_iteration_with_too_many_late_commands_is_not_learned_from():
    loop, hook = _loop(late_at=range(6000, 6012), **{"ilc.max_bad_fraction": 0.002})   # 12 of 5000 > 0.2 %
    _samples(loop, hook, 3 * 5000 + 1)
    ctl = loop.controller
    assert ctl.boundaries == 3 and ctl.unlearned_late == 1 and ctl.learned == 2
    assert ctl.late_marks == 12


def test_a_few_late_commands_leave_their_window_out_of_the_trace_and_the_iteration_learns():
    loop, hook = _loop(late_at=(5200,), **{"ilc.max_bad_fraction": 0.002, "ilc.bad_window": 5})
    _samples(loop, hook, 5210)
    ilc = loop.controller.ilc
    # the trace of iteration 2: samples 5000..5209, but not the 5 after the late command (bins 201..205)
    missing = [j for j in range(ilc.n) if not ilc._seen[j]]
    assert missing[:5] == [201, 202, 203, 204, 205] and len(missing) == ilc.n - (210 - 5)
    _samples(loop, hook, 5000)
    assert loop.controller.learned == 2 and loop.controller.unlearned_late == 0


def test_deferred_update_equals_the_inline_update_of_the_same_trace_and_swaps_in_when_ready():
    inline, hi = _loop()
    jobs: list = []
    deferred, hd = _loop(defer=jobs)
    _samples(inline, hi, 5000 + 1)
    _samples(deferred, hd, 5000 + 1)
    ci, cd = inline.controller, deferred.controller
    assert ci.learned == 1 and cd.learned == 0 and cd.update_pending and len(jobs) == 1
    _samples(deferred, hd, 7)            # the worker is busy: the old signal plays, nothing is recorded
    assert cd.swap_samples == 1 + 7 and not any(cd.ilc._seen)       # the index sample and 7 more
    assert 0 < sum(cd.ilc._pre) <= 8     # kept apart, to be carried over to the new signal
    jobs.pop()()                         # the worker is done
    _samples(deferred, hd, 1)
    assert not cd.update_pending and cd.learned == 1 and cd.swap_samples_max == 8
    assert cd.ilc.u == ci.ilc.u          # the same numbers as the inline update at the index


def _rms_by_iteration(swap_after: int | None, iterations: int) -> list[float]:
    """True e_rms (nm) per iteration, the update inline (None) or swapped in ``swap_after`` samples after its index."""
    p = P.load("nominal")
    loop = ClosedLoop(p)
    jobs: list = []
    if swap_after is not None:
        loop.controller.defer = lambda fn: jobs.append([fn, 0])

    def hook(s, c) -> None:
        for job in jobs:
            job[1] += 1
            if job[1] >= swap_after:
                job[0]()
        jobs[:] = [j for j in jobs if j[1] < swap_after]
    return [r.true.e_rms_nm for r in loop.run(iterations, hook)]


def test_a_swap_late_in_the_revolution_carries_the_samples_before_it_over_and_keeps_the_floor():
    """The real-time loop's worker swaps an update in ~600 samples after its index.  Those samples were played
    with the replaced signal; left out of the next trace, they never learned: a floor of 10 nm at iteration 8
    against 2.1 inline.  Carried over by the model (e + T du), the floor is the inline one."""
    inline = _rms_by_iteration(None, 8)
    late = _rms_by_iteration(600, 8)
    assert late[0] == inline[0]                      # iteration 1: nothing learned yet, the same numbers
    assert late[-1] < 1.3 * inline[-1] and late[-1] < 3.0, (late, inline)


def test_the_warm_up_of_the_update_changes_nothing():
    """Controller.warm_up runs the worker's update once on a copy before the loop's clock starts."""
    cold, hc = _loop()
    warm, hw = _loop()
    warm.controller.warm_up()
    _samples(cold, hc, 2 * 5000 + 1)
    _samples(warm, hw, 2 * 5000 + 1)
    assert warm.controller.ilc.u == cold.controller.ilc.u and warm.controller.learned == cold.controller.learned == 2
    assert warm.controller.u == cold.controller.u


def test_a_learned_signal_carries_its_array_and_peak_and_the_trace_is_a_typed_buffer():
    mem = _memory()
    new = mem.compute(mem.take_trace())
    assert list(new.array) == list(new) and new.peak == max(map(abs, new))
    assert not new.array.flags.writeable
    assert isinstance(mem._trace, array) and isinstance(mem._seen, bytearray)


def test_a_pending_update_is_dropped_by_a_reset_of_learning():
    jobs: list = []
    loop, hook = _loop(defer=jobs)
    _samples(loop, hook, 5001)
    loop.controller.reset_learning()
    jobs.pop()()
    _samples(loop, hook, 2)
    assert loop.controller.learned == 0 and not any(loop.controller.ilc.u)


def test_timing_log_takes_an_iteration_and_summarizes_it():
    log = rt.TimingLog(capacity=10)
    for i in range(12):
        log.add(1e-6 * (i + 1))
    log.late, log.missing = 2, 1
    buf, n, late, missing = log.take()
    assert (n, late, missing) == (10, 2, 1) and log.n == 0 and log.overflow == 0
    s = rt.summarize(7, buf, n, late, missing)
    assert s["iteration"] == 7 and s["max_us"] == pytest.approx(10.0) and s["p50_us"] == pytest.approx(5.5)
    assert "-" in rt.format_timing(None) and " 2 " in rt.format_timing(s)
    empty = rt.summarize(1, array("d"), 0, 0, 0)
    assert math.isnan(empty["p99_us"])


def test_clock_line_maps_stamps_to_the_earliest_arrivals():
    line = rt.ClockLine(learn=10)
    scale = 2.0                          # a simulator at rate factor 0.5
    got = None
    for k in range(100):
        delay = 30e-6 if k % 7 else 5e-6
        got = line.latched(k * 1e-4, 100.0 + scale * k * 1e-4 + delay)
    assert line.scale == pytest.approx(scale, rel=0.05)     # from the first arrivals, their jitter in it
    arrival = 100.0 + scale * 99e-4 + 30e-6
    assert got == line.offset + line.scale * 99e-4 and arrival - 100e-6 < got <= arrival


def test_clock_line_starts_again_for_a_new_stream_and_after_a_reset():
    """A restarted drive (stamps back to 0) and a stream that stood (a fault reset): without a new line every
    later command measured seconds late, and no iteration was learned from again."""
    line = rt.ClockLine(learn=10)
    for k in range(50):
        line.latched(5.0 + k * 1e-4, 100.0 + k * 1e-4)
    # the drive restarts its stamps 3 s later: the old line would put these latches 5 s in the past
    assert line.latched(0.0, 103.0) is None and line.restarts == 1
    for k in range(1, 50):
        got = line.latched(k * 1e-4, 103.0 + k * 1e-4)
    assert got == pytest.approx(103.0 + 49e-4, abs=1e-9)
    # the stream stood 2 s (a stale fault) and goes on from the next stamp: reset, then the host's new offset
    line.reset()
    assert line.restarts == 2
    for k in range(50, 100):
        got = line.latched(k * 1e-4, 105.0 + k * 1e-4)
    assert got == pytest.approx(105.0 + 99e-4, abs=1e-9)


def _clocks():
    """Wall and CPU clocks a test moves by hand, and ``run(governor, duty, windows)``: 0.1 s windows at that duty,
    the governor looking once a window."""
    t, cpu = [0.0], [0.0]

    def run(governor, duty, windows):
        for _ in range(windows):
            t[0] += 0.1
            cpu[0] += 0.1 * duty
            governor.update()
    return t, cpu, run


def test_duty_governor_cuts_the_spin_above_the_rt_budget_and_restores_it_below():
    """The kernel stops a FIFO thread busy > 95 % of a second for ~50 ms: the spin is what the loop can give up."""
    from fts_control.ros.realtime import DutyGovernor
    t, cpu, feed = _clocks()
    g = DutyGovernor(40e-6, 0.85, window=0.09, clock=lambda: t[0], cpu_clock=lambda: cpu[0])

    def run(duty, windows):
        feed(g, duty, windows)
    run(0.5, 3)
    assert g.spin == 40e-6 and g.cuts == 0          # under the budget: untouched
    run(0.95, 1)
    assert g.spin == 20e-6 and g.cuts == 1          # over it: halved at the next look
    run(0.95, 2)
    assert g.spin == 5e-6 and g.cuts == 3
    run(0.6, 20)
    assert g.spin == 40e-6                          # back, in tenths, never above the configured spin
    t[0] += 0.04                                    # within a window: no look, no change
    cpu[0] += 0.04
    assert g.update() == 40e-6
    none = DutyGovernor(40e-6, None, clock=lambda: t[0], cpu_clock=lambda: cpu[0])
    run(1.0, 3)
    assert none.update() == 40e-6                   # no throttle (sched_rt_runtime_us -1): the spin stays


def test_duty_governor_takes_the_slow_thread_off_fifo_when_the_spin_is_not_enough():
    """Traced 2026-12-24: the slow thread, FIFO beside the hot one, kept both at a duty of 0.98-1.0 for 0.66 s with
    the spin cut to 0, and the kernel's RT throttle stopped them 45 ms.  Over budget with the spin below a tenth,
    the governor takes the slow thread off SCHED_FIFO; under budget - 0.05 it gives it back, then the spin."""
    from fts_control.ros.realtime import DutyGovernor
    t, cpu, feed = _clocks()
    calls = []

    def yield_slow(on):
        calls.append(on)
        return True
    g = DutyGovernor(40e-6, 0.85, window=0.09, clock=lambda: t[0], cpu_clock=lambda: cpu[0], yield_slow=yield_slow)

    def run(duty, windows):
        feed(g, duty, windows)
    run(1.0, 4)
    assert g.spin == 2.5e-6 and calls == [] and g.slow_fifo    # the spin first: 40 -> 20 -> 10 -> 5 -> 2.5 us
    run(1.0, 1)
    assert calls == [False] and not g.slow_fifo and g.slow_yields == 1
    run(1.0, 3)
    assert calls == [False]                                    # once off, not asked again
    run(0.7, 1)
    assert calls == [False, True] and g.slow_fifo and g.spin < 4e-6   # back first, the spin after
    run(0.7, 20)
    assert g.spin == 40e-6 and calls == [False, True]
    refused = DutyGovernor(40e-6, 0.85, window=0.09, clock=lambda: t[0], cpu_clock=lambda: cpu[0],
                           yield_slow=lambda on: False)             # (not permitted: nothing changes but the spin)
    feed(refused, 1.0, 8)
    assert refused.slow_fifo and refused.slow_yields == 0 and refused.spin < 1e-6


def test_os_setup_logs_each_refusal(monkeypatch):
    from types import SimpleNamespace

    from fts_control.ros import realtime

    def refuse(*_a):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime.os, "sched_setaffinity", refuse)
    lines: list[str] = []
    got = realtime.os_setup(SimpleNamespace(priority=50, cpu=0, mlock=False), lines.append)
    assert got["fifo"] == 0 and got["cpu"] is None
    assert any("SCHED_FIFO" in ln and "refused" in ln for ln in lines)
    assert any("affinity" in ln and "refused" in ln for ln in lines)


def test_a_late_command_is_predicted_as_the_command_the_drive_held():
    """A command that missed its latch never acted: the DAC held the one before (issue 12)."""
    from fts_control.core.config import ObserverConfig
    from fts_control.core.model import SecondOrderModel
    from fts_control.core.observer import DelayPredictor
    p = P.load("nominal")
    model = SecondOrderModel(p["model.a1"], p["model.a2"], p["model.b"])
    for delay in (0, 1, 2):
        cfg = ObserverConfig(delay_samples=delay, accel_noise=p["observer.accel_noise"],
                             dist_noise=p["observer.dist_noise"])
        late, held = DelayPredictor(model, TS, cfg), DelayPredictor(model, TS, cfg)
        for obs, u2 in ((late, 0.7), (held, 0.2)):
            obs.update(1e-6)
            obs.commit(0.2)
            obs.update(1.1e-6)
            obs.commit(u2)
        late.hold_last(0.2)
        assert late.update(1.2e-6) == held.update(1.2e-6), delay
        late.commit(0.3)
        held.commit(0.3)
        assert late.update(1.3e-6) == held.update(1.3e-6), delay


@pytest.mark.parametrize("mode", ["hold", "extrapolate"])
def test_a_late_mark_predicts_what_the_drive_put_out_over_its_interval(mode):
    """The observer gets, for the late command's interval, what the drive's DAC had (dac.on_missing): the command
    before (hold) or its first-order continuation, d1 + (d1 - d2) (extrapolate); the law's output is unchanged."""
    loop, hook = _loop(late_at=(5100,), **{"dac.on_missing": mode})
    seen = {}

    def spy(s, c):
        if s.k == 5098:
            seen["before2"] = c.u
        if s.k == 5099:
            seen["before"] = c.u
        hook(s, c)
        if s.k == 5100:
            seen["sent"], seen["predicted"] = c.u, c.observer._sent[-1]
    for _ in loop.run(10**6, on_sample=spy, max_samples=5101):
        pass
    b1, b2 = seen["before"], seen["before2"]
    assert abs(b1 - b2) < 0.1                             # (within dac.extrapolate_slew)
    assert seen["predicted"] == (b1 if mode == "hold" else b1 + (b1 - b2)) and seen["predicted"] != seen["sent"]


def test_the_dac_fallback_by_hand():
    from fts_control.core.dac_fallback import DacFallback
    d = DacFallback("extrapolate", 2, 1.0)
    d.put(1.0)
    d.put(1.5)
    assert d.missing() == 2.0 and d.missing() == 2.5     # the last step continued, twice
    assert d.missing() == 2.5 and d.missing() == 2.5     # then held
    assert d.put(0.3) == 0.3 and d.missing() == 0.3 - 1.0   # a jump: continued at the slew bound only
    h = DacFallback("hold", 10, 1.0)
    h.put(1.0)
    h.put(1.5)
    assert h.missing() == 1.5 and h.missing() == 1.5
    s = d.state()
    d.missing()
    d.restore(s)
    assert d.state() == s
    with pytest.raises(ValueError, match="dac.on_missing"):
        DacFallback("ramp", 1, 1.0)


def test_the_slow_thread_shares_the_hot_threads_cpu(monkeypatch):
    from types import SimpleNamespace

    from fts_control.ros import realtime
    monkeypatch.setattr(realtime.os, "sched_getaffinity", lambda _pid: {0, 1, 3})
    assert realtime.hot_cpu(SimpleNamespace(cpu=2)) == {2}
    assert realtime.hot_cpu(SimpleNamespace(cpu=-1)) == {3}          # the last the process may use
    assert realtime.hot_cpu(SimpleNamespace(cpu=-2)) is None         # floating


def test_the_composed_loop_takes_a_jump_of_the_drives_stamps_at_once():
    """A controller late by 2.1 ms gets the drive's newest sample, 21 ahead: the composed loop's guard takes it at
    once (up to the watchdog's timeout) and the law re-enters there; with the stream's window (1 ms) it was
    rejected as stamp_ahead until safety.stamp_follow samples had confirmed the jump, the output held meanwhile."""
    from fts_control.core.safety import SafeController
    from fts_control.ros.realtime import trust_drive_stamps
    p = P.load("nominal", overrides={"law": "ilc_asmc", "safety.time_base": "wall", "safety.watchdog_timeout": 0.05,
                                     "safety.stamp_window": 0.001})
    w = 4 * math.pi

    def feed(safe, ks):
        for k in ks:
            safe.step(0.0, w * k * 1e-4, w, k * 100000, k * 1e-4)
        return safe.steps

    for trusted in (False, True):
        safe = SafeController.from_params(p)
        if trusted:
            trust_drive_stamps(safe)
        assert feed(safe, range(1, 11)) == 10
        steps = feed(safe, [31, 32])
        assert steps == (12 if trusted else 10), trusted
        assert safe.guard.counts["stamp_ahead"] == (0 if trusted else 2)
        assert safe.reentries == (1 if trusted else 0) and not safe.faulted
        assert safe.drive_latches == trusted


@pytest.mark.parametrize("unanswered", [False, True])
def test_a_reentry_after_unanswered_latches_coasts_with_what_the_drive_put_out(unanswered):
    """A gap no command answered (a free-running drive's latches while the controller was late): the observer
    coasts with the DAC's rule over them (dac.on_missing extrapolate: the first-order hold of its last two
    voltages) and the law re-enters asking for the last of them; samples answered with the held output coast
    with that output (as before)."""
    import copy
    ctrl = Controller(P.load("nominal", overrides={"law": "ilc_asmc", "dac.on_missing": "extrapolate"}))
    w = 4 * math.pi
    for k in range(1, 200):                          # on the path: the command follows its slope
        ctrl.step(ctrl.path.eval(w * k * 1e-4)[0], w * k * 1e-4, w)
    u_out, missed = ctrl.u, 8
    assert abs(u_out) < 5.0
    twin_dac, twin_obs = copy.deepcopy(ctrl.dac), copy.deepcopy(ctrl.observer)
    ctrl.reenter(u_out, missed, unanswered=unanswered)
    volts = [twin_dac.missing() for _ in range(missed)] if unanswered else u_out
    twin_obs.coast(missed, volts)
    assert ctrl.observer.x == twin_obs.x
    assert ctrl._reenter_u == (volts[-1] if unanswered else u_out)
    if unanswered:
        assert volts[-1] != u_out                    # the drive went on with the slope


def test_the_safety_layer_says_whether_a_gap_was_answered():
    """With a drive whose clock goes on (the composed real-time loop), a gap of latches the controller never saw
    re-enters as unanswered; one with samples the guard rejected (answered with the held output) does not."""
    from fts_control.core.safety import SafeController
    p = P.load("nominal", overrides={"law": "ilc_asmc", "safety.time_base": "wall", "safety.watchdog_timeout": 0.05,
                                     "safety.stamp_window": 0.05})
    w = 4 * math.pi
    for reject in (False, True):
        safe = SafeController.from_params(p)
        assert not safe.drive_latches                    # offline, lockstep, topics: a gap's samples were held
        safe.drive_latches = True                        # (the composed real-time loop's: trust_drive_stamps)
        got = []
        ctrl = safe.controller
        real = ctrl.reenter

        def spy(u, missed=0, unanswered=False, got=got, real=real):
            got.append((missed, unanswered))
            real(u, missed, unanswered)
        ctrl.reenter = spy
        for k in range(1, 11):
            safe.step(0.0, w * k * 1e-4, w, k * 100000, k * 1e-4)
        if reject:
            safe.step(float("nan"), w * 12e-4, w, 12 * 100000, 12e-4)      # rejected: answered, held
        safe.step(0.0, w * 20e-4, w, 20 * 100000, 20e-4)
        assert got == [(9, not reject)], reject


def test_the_hot_threads_sleep_runs_at_the_wake_switch_interval_and_restores_the_runs(monkeypatch):
    """wait_until's sleep is taken at ``wake_switch`` (the slow thread's GIL is then asked back within it), the
    interval in force is back once awake, and a deadline already near is only spun to (no sleep, no change)."""
    import sys

    from fts_control.ros import realtime
    seen: list[float] = []
    monkeypatch.setattr(realtime.time, "sleep", lambda s: seen.append(sys.getswitchinterval()))
    old = sys.getswitchinterval()
    try:
        sys.setswitchinterval(realtime.SWITCH_INTERVAL)
        run = sys.getswitchinterval()
        t = [0.0]

        def clock() -> float:
            t[0] += 1e-5
            return t[0]
        realtime.wait_until(1e-3, 4e-5, clock, wake_switch=realtime.WAKE_SWITCH_INTERVAL)
        assert seen == [pytest.approx(realtime.WAKE_SWITCH_INTERVAL)]
        assert sys.getswitchinterval() == run and t[0] >= 1e-3
        realtime.wait_until(t[0] + 2e-5, 4e-5, clock, wake_switch=realtime.WAKE_SWITCH_INTERVAL)
        assert len(seen) == 1 and sys.getswitchinterval() == run
        realtime.wait_until(t[0] + 1e-3, 4e-5, clock)                      # without: the run's interval
        assert len(seen) == 2 and seen[-1] == run
    finally:
        sys.setswitchinterval(old)
    # a waker that times out faster than the holder can be switched to starves it (a livelock at <= 5 us here)
    assert 1e-5 <= realtime.WAKE_SWITCH_INTERVAL < realtime.SWITCH_INTERVAL


def test_the_hot_paths_hand_overs_reach_the_slow_thread_after_its_service_in_order():
    """AfterService holds what a service hands over and submits it at once, in order, when flushed (one call)."""
    from fts_control.ros import realtime
    calls: list[list] = []
    after = realtime.AfterService(lambda fns: calls.append(list(fns)))
    after.flush()
    assert calls == []                                   # nothing handed over: no wake-up
    a, b = (lambda: None), (lambda: None)
    after(a)
    after(b)
    assert calls == []                                   # held during the service
    after.flush()
    assert calls == [[a, b]]
    after.flush()
    assert calls == [[a, b]]                             # each job once
