"""The fault cases on the controller's inputs while it runs: parameters, spindle, lost and bad samples, bad phase.

Every case is a function ``fault_*(cell) -> list[FaultResult]`` on a started, warmed-up
:class:`~fts_control.campaign.processes.Cell`; it injects through the relay (or a parameter
of a node), waits for events (a status, a count of samples, an iteration's metrics) and
records its checks.  The expected rejections are counted by the relay as it sends them.
"""
from __future__ import annotations

import math
import time

from .checks import (
    FaultResult,
    FileWatch,
    Window,
    ensure_ok,
    latched_fault_checks,
    learned,
    level,
    no_silent_runaway,
    rms_after,
    settle,
    state,
    sup_check,
    tail,
    tracking_checks,
    unlearned_rms,
)
from .harness import dval
from .monitor import WARN_LEVEL
from .processes import Cell
from .relay import Action


def fault_parameter_out_of_range(cell: Cell, name: str = "smc.k_n", value: float = -5.0) -> list[FaultResult]:
    """A live parameter set out of range while running: refused naming the parameter; the run goes on."""
    h = cell.h
    r = FaultResult(f"parameter out of range while running ({name} := {value:g})")
    t0 = time.monotonic()
    d0 = h.diag()
    w = Window(cell)
    before = h.get_parameter("controller", name)
    res = h.set_parameter("controller", name, value)
    r.check("refused", not res.successful, res.reason)
    r.check("reason names the parameter and its allowed range", name in res.reason
            and ("allowed" in res.reason or ("Min" in res.reason and "Max" in res.reason)), res.reason)
    after = h.get_parameter("controller", name)
    r.check("value unchanged", after == before, f"{before} -> {after}")
    fixed = h.set_parameter("controller", "model.b", 20.0)
    r.check("a start-up parameter is refused too", not fixed.successful and "model.b" in fixed.reason, fixed.reason)
    n0 = len(h.mon.u)
    rms = rms_after(h, time.monotonic(), skip=0, take=1)
    d1 = h.diag()
    sup_check(cell, r, "the run continues unaffected", len(h.mon.u) - n0 > 1000 and state(d1) == "OK"
              and dval(d1, "faults") == dval(d0, "faults") and bool(rms) and rms[0] < 0.5 * unlearned_rms(h),
              f"state {state(d1)}, e_rms {rms}")
    r.kept.update(reason=res.reason, value_after=after, e_rms_next_nm=[round(x, 2) for x in rms])
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"refused: '{res.reason[:70]}'; value stays {after}"
    return [r.finish()]


def fault_spindle_stop(cell: Cell) -> list[FaultResult]:
    """spindle.rpm := 0 on the simulator: latched fault, safe voltage, learning frozen; rpm 120 + reset: resumes."""
    h = cell.h
    safe = cell.params["safety.safe_voltage"]
    rpm = cell.params["spindle.rpm"]
    r = FaultResult(f"spindle stop (spindle.rpm := 0, later {rpm:g})")
    t0 = time.monotonic()
    learned0 = learned(h.diag())
    fw = FileWatch(h, cell.persistence_path) if cell.persistence_path else None
    w = Window(cell)
    res = h.set_parameter("simulator", "spindle.rpm", 0.0)
    r.check("spindle stopped (SetParameters accepted)", res.successful, res.reason)

    def at_safe() -> bool:
        last = h.mon.u[-200:]
        return len(last) == 200 and all(u == safe for u in last)

    def restart_spindle() -> None:
        h.run_until(at_safe, h.revs(1))
        last = list(h.mon.u[-200:])
        r.check("output at the safe voltage while the spindle stands", at_safe(), f"last {last[-3:]}")
        res2 = h.set_parameter("simulator", "spindle.rpm", rpm)
        r.check("spindle restarted", res2.successful, res2.reason)
    reason = latched_fault_checks(cell, r, learned0, ("spindle stopped",), fw, restart_spindle)
    rms = rms_after(h, time.monotonic(), skip=0, take=1)
    first = unlearned_rms(h)
    sup_check(cell, r, "tracking with the kept learned signal after the reset", bool(rms) and rms[-1] < 0.5 * first,
              f"e_rms {rms} vs unlearned {first:.1f} nm")
    if fw is not None:
        fw.close()
    r.kept.update(e_rms_after_reset_nm=[round(x, 2) for x in rms])
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"latched '{reason[:38]}', {safe} V held, learning frozen at "
                 f"{r.kept.get('learned_while_faulted')} "
                 f"(file unchanged), reset: e_rms {[round(x, 1) for x in rms]} nm")
    return [r.finish()]


def fault_dropped_samples(cell: Cell, short: int = 100, long: int = 1000) -> list[FaultResult]:
    """Samples lost on the way while the DAC holds the last command: a short loss survived, a long one latched.

    In lockstep the relay answers each dropped sample itself with the last command (as the
    free-running simulator's DAC holds it), so the simulator goes on and the controller sees
    the stamp gap; in free-running mode the samples are just not forwarded.
    """
    h = cell.h
    kind = "drop_hold" if cell.mode == "lockstep" else "drop"
    ts = cell.sample_time
    limit = int(round(cell.watchdog_timeout / ts))
    safe = cell.params["safety.safe_voltage"]
    out = []
    r = FaultResult(f"dropped samples, short ({short} < {limit} samples)")
    t0 = time.monotonic()
    if cell.time_base == "wall":
        ensure_ok(cell, r.name)
    d0 = h.diag()
    w = Window(cell)
    h.relay.inject(Action(kind, short))
    h.run_until(lambda: h.relay.idle, 10.0)
    h.caught_up()
    d1 = h.diag()
    r.check("samples dropped", w.relay_delta("dropped") == short, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short loss", state(d1) == "OK" and dval(d1, "faults") == dval(d0, "faults"),
            f"{(d1 or {}).get('fault_reason')}")
    r.kept.update(dropped=w.relay_delta("dropped"), state=state(d1))
    w.hold_checks(r)
    w.output_checks(r)
    rms = rms_after(h, time.monotonic(), skip=0, take=2)
    r.kept["e_rms_after_nm (informational)"] = [round(x, 1) for x in rms]
    r.seconds = time.monotonic() - t0
    r.details = (f"{short} samples ({short * ts * 1e3:.0f} ms) lost: state {state(d1)}; "
                 f"e_rms after {[round(x, 1) for x in rms]} nm (not a criterion)")
    out.append(r.finish())

    r = FaultResult(f"dropped samples, long ({long} > {limit} samples)")
    t0 = time.monotonic()
    if cell.time_base == "wall":
        ensure_ok(cell, r.name)
    learned0 = learned(h.diag())
    w = Window(cell)
    h.relay.inject(Action(kind, long))
    h.run_until(lambda: h.relay.idle, 30.0)
    r.check("samples dropped", w.relay_delta("dropped") == long, f"{w.relay_delta('dropped')}")
    reason = latched_fault_checks(cell, r, learned0, ("missing", "stale"))
    w.hold_checks(r)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{long} samples lost: latched '{reason[:42]}', ramp to {safe} V, learning frozen, reset"
    out.append(r.finish())
    return out


def fault_samples_stop(cell: Cell, short_s: float = 0.02, long_s: float = 1.0, tries: int = 3) -> list[FaultResult]:
    """The encoder stream stops (wall-clock watchdog): a short pause survived, a long one latched and ramped.

    The pause is a wall-clock time because it is the fault itself: the watchdog runs on the wall
    clock.  So does every stall of a busy host: a "stale" fault during the short pause is judged
    against how long the controller really went without a sample (:attr:`Monitor.stalls
    <fts_control.campaign.monitor.Monitor.stalls>`): beyond its watchdog it is a correct alarm of a
    host stall, not of the injected pause (then the short pause is tried again, at most ``tries``
    times); within it, a false alarm.
    """
    h = cell.h
    out = []
    timeout = cell.watchdog_timeout
    safe = cell.params["safety.safe_voltage"]
    r = FaultResult(f"encoder samples stop, short ({short_s * 1e3:.0f} ms < {timeout * 1e3:.0f} ms)")
    t0 = time.monotonic()
    host_alarms: list[str] = []
    for _ in range(tries):
        ensure_ok(cell, r.name)
        d0 = h.diag()
        w = Window(cell)
        t_a = time.monotonic()
        h.relay.drop_for(short_s)
        h.run_until(lambda: h.relay.idle, 5.0)
        h.caught_up()
        d1 = h.diag()
        stall = h.mon.longest_stall(t_a)
        faulted = state(d1) != "OK" or dval(d1, "faults") != dval(d0, "faults")
        reason = (d1 or {}).get("fault_reason", "")
        if faulted and "stale" in reason and stall > timeout:
            host_alarms.append(f"{reason} (the cell stood {stall:.2f} s)")
            continue                          # a correct alarm of the host's stall: the pause was not short
        break
    r.check("samples stopped", w.relay_delta("dropped") > 0, f"{w.relay_delta('dropped')}")
    r.check("no fault for a short stop (a stale fault only where the cell really stood longer than the watchdog)",
            not faulted or (bool(host_alarms) and len(host_alarms) == tries),
            f"{state(d1)}: {reason}; the cell stood at most {stall:.3f} s (watchdog {timeout:g} s)")
    if host_alarms:
        cell.notes += [f"short stop: host stall alarmed correctly: {a}" for a in host_alarms]
    r.kept.update(longest_stall_s=round(stall, 3), host_stall_alarms=host_alarms, state=state(d1))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"stream paused {short_s * 1e3:.0f} ms: state {state(d1)}, the cell stood at most {stall:.2f} s"
                 + (f"; {len(host_alarms)} host stall(s) > {timeout:g} s alarmed correctly" if host_alarms else ""))
    out.append(r.finish())

    r = FaultResult(f"encoder samples stop, long ({long_s:.1f} s > {timeout * 1e3:.0f} ms)")
    t0 = time.monotonic()
    ensure_ok(cell, r.name)
    learned0 = learned(h.diag())
    w = Window(cell)
    n0 = len(h.mon.u)
    u_before = h.mon.u[-1] if len(h.mon.u) else math.nan
    h.relay.drop_for(long_s)
    h.run_until(lambda: h.relay.idle, long_s + 5.0)
    during = list(h.mon.u[n0:])
    # no sample comes: the controller's own timer trips the watchdog and ramps the output down at the slew rate
    r.check("output ramped to the safe voltage while no sample came", bool(during) and during[-1] == safe,
            f"{len(during)} outputs during the stop, last {during[-1:]}")
    r.kept.update(outputs_while_stopped=len(during), u_before_V=round(u_before, 4))
    reason = latched_fault_checks(cell, r, learned0, ("stale",), stall_timeout=timeout)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"no sample for {long_s:.1f} s: latched '{reason[:30]}', {len(during)} ramp outputs "
                 f"{u_before:.2f} -> {safe} V without samples, reset")
    out.append(r.finish())
    return out


def bad_encoder_plan(y_max: float) -> list[Action]:
    """Bursts of NaN, +-Inf and out-of-range y (beyond ``safety.y_max``), duplicated and out-of-order stamps:
    1000 bad samples."""
    plan = []
    for kind, value, n in (("y", math.nan, 200), ("y", math.inf, 100), ("y", -math.inf, 100),
                           ("y", 1000 * y_max, 100), ("y", -5 * y_max, 100), ("dup", 0.0, 200),
                           ("backwards", 0.0, 200)):
        plan += [Action(kind, n, value), Action("pass", 400)]
    return plan


def _cut(h) -> tuple[dict | None, float, int]:
    """A status of the controller to count from: (status, its arrival, re-publications of uncertain side).

    The second status from now (the first may have been computed before what is in flight was taken);
    the natural duplicates the relay forwarded since the status before it may have reached the controller
    before or after the status was computed.
    """
    h.diag(after=time.monotonic(), timeout=20.0)
    t_prev = time.monotonic()
    d = h.diag(after=t_prev, timeout=20.0)
    t = next((tt for tt, x in reversed(h.mon.diags) if x is d), time.monotonic())
    return d, t, h.relay.natural_between(t_prev, t)


BURST_NOT_LEARNED = "tracking still small after the bursts (the transient is not learned)"


def fault_bad_encoder_input(cell: Cell) -> list[FaultResult]:
    """Bursts of bad encoder samples: all rejected and counted, no fault, nothing learned from them."""
    h = cell.h
    r = FaultResult("bad encoder input: NaN/Inf/out-of-range y, duplicate + old stamps")
    t0 = time.monotonic()
    rms_before = settle(h)
    # the counts are compared between two statuses of the controller: the simulator's re-publications of a
    # sample (a busy host: its answer came late) are kept from the controller meanwhile, so what crosses
    # those cuts in flight is not a matter of the host's speed (heartbeats still pass: counted on both sides)
    h.relay.absorb_repeats = True
    try:
        d0, t_d0, amb0 = _cut(h)
        learned0 = learned(d0)
        w = Window(cell)
        h.relay.inject(*bad_encoder_plan(cell.params["safety.y_max"]))
        r.check("all bad inputs sent", h.run_until(lambda: h.relay.idle, 60.0))
        h.caught_up()
        d1, t_d1, amb1 = _cut(h)
        bad = w.bad_delta()
    finally:
        h.relay.absorb_repeats = False
    r.bad_inputs = sum(bad.values())
    natural = h.relay.natural_between(t_d0, t_d1)
    seen = int(dval(d1, "rejected_inputs") - dval(d0, "rejected_inputs"))
    nophase = int(dval(d1, "samples_without_phase") - dval(d0, "samples_without_phase"))

    def within(n: int, expected: int) -> bool:
        # a heartbeat forwarded between a status's publication and its arrival is on one side of the cut only
        return expected - amb1 <= n <= expected + amb0
    # (the simulator's own re-publications of an unanswered sample are duplicates too)
    r.check("every bad input rejected and counted on /diagnostics", within(seen, r.bad_inputs + natural),
            f"rejected {seen}, sent {r.bad_inputs} + {natural} re-published (+{amb0}/-{amb1} at the cuts)")

    def by(reason: str) -> int:
        return int(dval(d1, f"rejected.{reason}", 0) - dval(d0, f"rejected.{reason}", 0))
    for reason in ("y_nan", "y_inf", "y_range"):
        r.check(f"rejected.{reason} = sent", by(reason) == bad.get(reason, 0), f"{by(reason)} vs {bad.get(reason)}")
    r.check("rejected.stamp_duplicate = sent", within(by("stamp_duplicate"), bad.get("stamp_duplicate", 0) + natural),
            f"{by('stamp_duplicate')} vs {bad.get('stamp_duplicate', 0)} + {natural} re-published")
    # an out-of-order sample older than the newest phase message has no phase: rejected as theta_nan
    back = by("stamp_backwards") + by("theta_nan")
    r.check("rejected.stamp_backwards (+ without phase) = sent", back == bad.get("stamp_backwards", 0)
            and nophase <= bad.get("stamp_backwards", 0), f"{back} (no phase {nophase})")
    r.check("no fault latched", state(d1) == "OK" and dval(d1, "faults") == dval(d0, "faults"), f"{state(d1)}")
    r.check("reported on /diagnostics (WARN: bad inputs rejected)", level(d1) == WARN_LEVEL
            and "rejected" in (d1 or {}).get("_message", ""), (d1 or {}).get("_message", ""))
    # the iteration that saw the bursts is over after the first metrics; the next two must still track
    rms = rms_after(h, time.monotonic(), skip=1, take=2)
    # learning pauses for the iteration that lost samples and resumes one boundary later; /diagnostics
    # comes at 1 Hz, so wait for one that is newer than those boundaries
    h.run_until(lambda: learned(h.diag()) > learned0, 15.0)
    d2 = h.diag()
    sup_check(cell, r, "learning continued", learned(d2) > learned0, f"{learned0} -> {learned(d2)}")
    limit = 2.0 * rms_before + 10.0
    sup_check(cell, r, BURST_NOT_LEARNED, len(rms) == 2 and max(rms) <= limit,
              f"e_rms {[round(x, 1) for x in rms]} nm, before {rms_before:.1f}, limit {limit:.1f}")
    r.kept.update(bad_sent=bad, rejected=seen, natural_duplicates=natural, e_rms_before_nm=round(rms_before, 2),
                  e_rms_after_nm=[round(x, 2) for x in rms], learned_before=learned0, learned_after=learned(d2))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"{r.bad_inputs} bad samples, {seen} rejected (incl. {natural} re-published), no fault; "
                 f"e_rms {rms_before:.1f} -> {[round(x, 1) for x in rms]} nm")
    return [r.finish()]


PHASE_OUT_OF_RANGE = (("theta", -1.0), ("theta", 7.0), ("theta", 1e9), ("omega", -4 * math.pi), ("omega", 1e6))
PHASE_NONFINITE = (("theta", math.nan), ("theta", math.inf), ("omega", math.nan), ("omega", math.inf))
PHASE_RANGE_REJECTED = "every sample extrapolated from an out-of-range phase message rejected"
PHASE_NONFINITE_SURVIVED = "controller survives NaN/Inf phase messages"


def _phase_burst(cell: Cell, r: FaultResult, corruptions, run: int, gap: int, check_name: str) -> None:
    h = cell.h
    d0 = h.diag(timeout=20.0) or h.last_diag()   # a fresh status (1 Hz; late on a loaded host), else the newest
    w = Window(cell)
    msgs0 = h.relay.bad_spindle_msgs
    plan = []
    for fld, value in corruptions:
        plan += [Action(fld, run, value), Action("pass", gap)]
    h.relay.inject_spindle(*plan)
    h.run_until(lambda: h.relay.idle or not cell.ctl.alive(), 60.0)
    h.caught_up(also=lambda: not cell.ctl.alive())
    bad = w.bad_delta()
    r.bad_inputs += sum(bad.values())
    msgs = h.relay.bad_spindle_msgs - msgs0
    r.kept[f"{check_name}: corrupt messages"] = msgs
    if not cell.ctl.alive():
        r.check(PHASE_NONFINITE_SURVIVED, False, f"controller exited with {cell.ctl.returncode()}: "
                f"{tail(cell.ctl.log(), 160)}")
        return
    # a status after the burst: at load 10-20 the controller's 1 Hz status was seen more than 20 s late
    d1 = h.diag(timeout=20.0) or h.diag(timeout=120.0)
    if d0 is None or d1 is None:
        r.check(check_name, False, "no controller status before and after the burst (campaign saw none)")
        return
    seen = int(dval(d1, "rejected_inputs", 0.0) - dval(d0, "rejected_inputs", 0.0))
    expected = sum(bad.values()) + w.relay_delta("natural_duplicates")
    # at the edges of a run, arrival order decides which message a sample uses; and since the nodes wait
    # for the phase message of a sample's own stamp and judge phase stamps (lockstep credits, stamp
    # window), the relay's model (the newest message at or before the stamp) is exact only to ~15 %
    tol = max(2 * len(corruptions), int(0.15 * expected))
    r.kept[f"{check_name}: rejected / bad samples"] = f"{seen} / {expected}"
    # one-sided: more rejections than bad samples would be good samples lost; fewer are samples whose bad
    # phase message the node's tracker dropped itself (extrapolating from the good ones), which is safe
    r.check(check_name, 0 < seen <= expected + tol, f"rejected {seen} of {expected} bad samples "
            f"({msgs} messages)")
    r.check("no fault latched", state(d1) == "OK", f"{state(d1)}")


def fault_corrupt_spindle(cell: Cell, run: int = 3, gap: int = 60) -> list[FaultResult]:
    """Spindle phase messages with out-of-range, then non-finite theta / omega: every affected sample rejected."""
    out = []
    r = FaultResult("corrupt spindle phase: theta < 0, > 2 pi, huge; omega < 0, huge")
    t0 = time.monotonic()
    w = Window(cell)
    _phase_burst(cell, r, PHASE_OUT_OF_RANGE, run, gap, PHASE_RANGE_REJECTED)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{r.kept.get(PHASE_RANGE_REJECTED + ': rejected / bad samples', '?')} bad samples rejected"
    out.append(r.finish())
    r = FaultResult("corrupt spindle phase: theta / omega NaN, Inf")
    t0 = time.monotonic()
    if not cell.ctl.alive():
        cell.restart_controller()
    w = Window(cell)
    _phase_burst(cell, r, PHASE_NONFINITE, run, gap, "every sample of a NaN/Inf phase message rejected")
    r.check(PHASE_NONFINITE_SURVIVED, cell.ctl.alive(), r.notes.get(PHASE_NONFINITE_SURVIVED, ""))
    w.output_checks(r, ("simulator",))        # the controller's survival is the check above
    r.seconds = time.monotonic() - t0
    r.details = ("controller died" if not cell.ctl.alive()
                 else f"{r.kept.get('every sample of a NaN/Inf phase message rejected: rejected / bad samples')} "
                      "bad samples rejected")
    out.append(r.finish())
    return out


# -- events that used to leave the loop off track with every node saying OK (issue 9) ------------------------
def fault_gap_at_peak(cell: Cell, gaps: tuple[int, ...] = (60, 90, 120)) -> list[FaultResult]:
    """Short open-loop gaps starting near a peak of the tool path: samples lost while the DAC holds (as
    :func:`fault_dropped_samples`), each shorter than the watchdog: no fault, and tracking comes back.

    The trigger of the old limit cycle at the slew limit (60-120 samples from near a peak of the sine);
    judged by the measured tracking, never by the status alone.
    """
    h = cell.h
    kind = "drop_hold" if cell.mode == "lockstep" else "drop"
    p = cell.params
    peak = p["reference.offset"] + 0.95 * p["reference.amplitude"]
    r = FaultResult(f"open-loop gaps near a peak ({', '.join(map(str, gaps))} samples, held output)")
    t0 = time.monotonic()
    ensure_ok(cell, r.name)
    w = Window(cell)
    rms_before = settle(h)
    d0 = h.diag()
    per_gap = []
    for n in gaps:
        t_ev = time.monotonic()
        dropped0 = h.relay.dropped
        h.relay.inject(Action("until_y", 1, peak), Action(kind, n))
        h.run_until(lambda: h.relay.idle, h.revs(1))
        h.caught_up()
        r.check(f"{n} samples dropped from near the peak", h.relay.dropped - dropped0 == n,
                f"{h.relay.dropped - dropped0}")
        rms = tracking_checks(cell, r, t_ev, rms_before)
        d1 = h.diag()
        r.check(f"gap of {n}: no fault (shorter than the watchdog)", state(d1) == "OK"
                and dval(d1, "faults") == dval(d0, "faults"), f"{state(d1)} {(d1 or {}).get('fault_reason', '')}")
        per_gap.append((n, [round(x, 1) for x in rms]))
        r.kept.pop("e_rms_after_nm", None)
    r.kept.update(e_rms_after_gap_nm=dict(per_gap), reentries=dval(h.last_diag(), "reentries"))
    w.hold_checks(r)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"before {rms_before:.1f} nm; after each gap (skip 1, next 2): " + \
        ", ".join(f"{n}: {v}" for n, v in per_gap)
    return [r.finish()]


ALARMS = ("following error", "saturation")


def fault_live_change(cell: Cell, name: str, bad: float, good: float) -> list[FaultResult]:
    """A live ``ros2 param set controller <name>`` to ``bad``, then back to ``good``: refused (a safety limit
    is not live), or survived, or alarmed (following error / saturation) and reset once put back; every way,
    tracking comes back within 2 iterations and no iteration is off track while the status says OK."""
    h = cell.h
    r = FaultResult(f"live {name} := {bad:g}, then {good:g}")
    t0 = time.monotonic()
    ensure_ok(cell, r.name)
    w = Window(cell)
    rms_before = settle(h)
    d0 = h.diag()
    t_ev = t_track = time.monotonic()            # tracking is judged from the reset when an alarm latched
    res = h.set_parameter("controller", name, bad)
    reason = ""
    if not res.successful:
        r.check("refused naming the parameter", name in res.reason, res.reason)
        r.check("value unchanged", h.get_parameter("controller", name) == good,
                f"{h.get_parameter('controller', name)}")
        h.set_parameter("controller", name, good)
        outcome = f"refused: {res.reason[:60]}"
    else:
        # one iteration under the bad value (or until an alarm latches)
        n_m = len(h.mon.metrics)
        h.run_until(lambda: len(h.mon.metrics) >= n_m + 2 or state(h.last_diag()) == "FAULT", h.revs(3))
        d1 = h.diag()
        back = h.set_parameter("controller", name, good)
        r.check(f"{name} put back to {good:g}", back.successful, back.reason)
        if state(d1) == "FAULT" or state(h.diag()) == "FAULT":
            d1 = h.diag(pred=lambda d: state(d) == "FAULT")
            reason = (d1 or {}).get("fault_reason", "")
            r.check("alarmed with its own cause (following error or saturation), ERROR on /diagnostics",
                    level(d1) == 2 and any(a in reason for a in ALARMS), reason)
            res2 = h.trigger("controller/reset_fault")
            t_track = time.monotonic()
            r.check("~/reset_fault clears it once the value is put back", res2.success, res2.message)
            h.diag(pred=lambda d: state(d) == "OK")
            outcome = f"alarmed: {reason[:50]}; reset"
        else:
            outcome = "survived without a fault"
    rms = tracking_checks(cell, r, t_track, rms_before)
    no_silent_runaway(cell, r, t_ev)              # from the change on: off track never without a fault
    d2 = h.diag()
    r.check("state OK at the end", state(d2) == "OK", f"{state(d2)} {(d2 or {}).get('fault_reason', '')}")
    r.kept.update(accepted=bool(res.successful), fault_reason=reason, outcome=outcome,
                  faults=dval(d2, "faults") - dval(d0, "faults"))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = f"{outcome}; e_rms {rms_before:.1f} -> {[round(x, 1) for x in rms]} nm"
    return [r.finish()]
