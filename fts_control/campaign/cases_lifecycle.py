"""The fault cases of the nodes' life: refused configurations at start, learned-signal files, killed and
stalled processes.

Managed start and the learned-signal files need no cell (a lone controller process is started
and its exit code and messages are read); the others take a started, warmed-up
:class:`~fts_control.campaign.processes.Cell`.  Each returns a list of
:class:`~fts_control.campaign.checks.FaultResult`.
"""
from __future__ import annotations

import math
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from ..core import params as P
from ..core import persistence
from ..core.controller import Controller
from .checks import (
    SUPERVISOR_RECOVERS,
    FaultResult,
    FileWatch,
    Window,
    ensure_ok,
    latched_fault_checks,
    learned,
    level,
    rms_after,
    settle,
    state,
    status_honest,
    sup_check,
    tail,
    tracking_checks,
    unlearned_rms,
)
from .harness import dval
from .processes import ROOT, Cell, isolated_env, start_controller

NO_ANNOUNCEMENT = "learning stopped while no boundary was announced"
SUPERVISOR_RESTART = "learning resumes once the restarted supervisor announces boundaries"


# -- managed start ------------------------------------------------------------------------------------------
def bad_toolpath_file(path: Path, line: int = 12) -> tuple[Path, int]:
    """config/toolpaths/sine20.csv with one broken row; (the file, that row's 1-based line)."""
    lines = (ROOT / "config" / "toolpaths" / "sine20.csv").read_text().splitlines()
    lines[line - 1] = "0.0959931,not-a-number"
    path.write_text("\n".join(lines) + "\n")
    return path, line


MALFORMED_YAML = "/**:\n  ros__parameters:\n    smc:\n      k_n: [1500.0\n    law: ilc_asmc\n"


def start_cases(wd: Path) -> list[tuple[str, list[str], list[str], str]]:
    """(name, extra arguments, words the message must hold, check name)."""
    yaml_file = wd / "malformed.yaml"
    yaml_file.write_text(MALFORMED_YAML)
    csv, line = bad_toolpath_file(wd / "broken_path.csv")
    slew = P.SPEC_BY_NAME["safety.slew_rate"]
    return [
        ("start: out-of-range parameter (safety.slew_rate := -1)", ["-p", "safety.slew_rate:=-1.0"],
         ["safety.slew_rate", "allowed", slew.range_text()], "exit code 2, message names the parameter and range"),
        ("start: malformed YAML parameter file", ["--params-file", str(yaml_file)], [str(yaml_file), "line "],
         "malformed YAML: exit code 2, a message naming the file and line, no traceback"),
        ("start: bad tool-path CSV (reference.kind table)",
         ["-p", "reference.kind:=table", "-p", f"reference.table_dirs:={wd}", "-p", f"reference.table_file:={csv}"],
         [str(csv), f"line {line}"],
         "exit code 2, message names the file and line"),
    ]


def fault_managed_start(env: dict | None = None, only: int | None = None) -> list[FaultResult]:
    """Out-of-range parameter, malformed YAML, bad tool-path CSV: refused at configure, exit code 2."""
    env = env if env is not None else isolated_env()
    out = []
    with tempfile.TemporaryDirectory(prefix="fts_start_") as wd:
        cases = start_cases(Path(wd))
        if only is not None:
            cases = [cases[only]]
        t0 = time.monotonic()
        procs = []
        for i, (name, extra, needles, check) in enumerate(cases):
            log = Path(wd) / f"controller.{i}.log"
            procs.append((name, start_controller(env, extra, log), log, needles, check))
        for name, p, log, needles, check in procs:
            r = FaultResult(name)
            try:
                p.wait(timeout=40)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            text = log.read_text(errors="replace")
            missing = [n for n in needles if n not in text]
            r.check(check, p.returncode == 2 and not missing and "Traceback" not in text,
                    f"exit code {p.returncode}, missing {missing}" + (", traceback" if "Traceback" in text else ""))
            lines = [ln for ln in text.splitlines() if ln.strip()]
            msg = next((ln for ln in reversed(lines) if ln.startswith("controller:")), lines[-1] if lines else "")
            r.kept.update(exit_code=p.returncode, message=msg[:400])
            r.seconds = time.monotonic() - t0
            r.details = f"exit {p.returncode}: {msg[:110]}"
            out.append(r.finish())
    return out


# -- learned-signal files ------------------------------------------------------------------------------------
def nominal_params(**overrides: Any) -> dict:
    """The parameters of the campaign's controller (nominal scenario, ILC-ASMC) with ``overrides``."""
    return P.load("nominal", overrides={"law": "ilc_asmc", **overrides})


def _fingerprint() -> dict:
    p = nominal_params()
    return persistence.fingerprint(p, Controller(p).path.fingerprint)


def corrupt_learned_file(path: Path) -> bytes:
    """A learned-signal file of this configuration with one payload byte flipped (checksum mismatch)."""
    n = nominal_params()["samples_per_iteration"]
    data = bytearray(persistence.encode([1e-3 * math.sin(k / 100) for k in range(n)], 3.0, 7, _fingerprint()))
    data[-100] ^= 0x40
    path.write_bytes(bytes(data))
    return bytes(data)


def mismatched_learned_file(path: Path) -> bytes:
    """A sound file learned under another configuration (law asmc, samples_per_iteration 4000)."""
    p = nominal_params(law="asmc", samples_per_iteration=4000)
    data = persistence.encode([0.0] * 4000, 3.0, 5, persistence.fingerprint(p, "sine"))
    path.write_bytes(data)
    return data


def quarantined(path: str | Path) -> list[Path]:
    path = Path(path)
    return sorted(path.parent.glob(path.name + ".rejected-*"))


def check_refused_file(r: FaultResult, path: str | Path, original: bytes, log: str, word: str) -> None:
    """Refused with a clear message, kept aside byte-identical, the original name not holding it any more."""
    q = quarantined(path)
    r.check("refused with a clear message", "learned-signal file refused" in log and word in log, tail(log, 200))
    r.check("kept aside byte-identical", len(q) == 1 and q[0].read_bytes() == original, f"{[x.name for x in q]}")
    r.check("not overwritten", not Path(path).exists() or Path(path).read_bytes() != original)
    m = re.search(r"learned-signal file refused \(([^)]*)\)", log)
    r.kept.update(kept_as=q[0].name if q else None, message=m.group(1)[:200] if m else None)
    r.details = f"refused ({(m.group(1) if m else '?')[-60:]}), kept as {q[0].name if q else None}"


def fault_mismatched_learned_file(env: dict | None = None, timeout: float = 30.0) -> list[FaultResult]:
    """A learned-signal file of another configuration at start: refused with a message, kept; starts fresh."""
    env = env if env is not None else isolated_env()
    r = FaultResult("start: learned-signal file of another configuration")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fts_learned_") as wd:
        path = Path(wd) / "learned.bin"
        log = Path(wd) / "controller.log"
        original = mismatched_learned_file(path)
        p = start_controller(env, ["-p", f"persistence.path:={path}"], log)
        # the event: the controller has refused the file and gone on to activate (it logs "active")
        t_end = time.monotonic() + timeout
        while (time.monotonic() < t_end and p.poll() is None
               and not (quarantined(path) and "active: output on" in log.read_text(errors="replace"))):
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        check_refused_file(r, path, original, log.read_text(errors="replace"), "another configuration")
        r.check("starts fresh and runs (exit 0 on SIGINT)", p.returncode == 0, f"exit {p.returncode}")
    r.seconds = time.monotonic() - t0
    return [r.finish()]


# -- processes killed and stalled -----------------------------------------------------------------------------
def fault_killed_controller(cell: Cell, down_samples: int = 20) -> list[FaultResult]:
    """SIGKILL the controller just after a save, restart it: it resumes from the file; the file is never corrupt.

    It stays down until the simulator re-published its unanswered sample ``down_samples`` times.
    """
    h = cell.h
    r = FaultResult("killed controller (SIGKILL mid-run, restart, persistence)")
    t0 = time.monotonic()
    path = cell.persistence_path
    if not path:
        raise ValueError("fault_killed_controller needs a cell with persistence_path")
    fw = FileWatch(h, path)
    h.run_until(lambda: fw.state is not None, h.revs(2))
    r.check("learned signal saved before the kill", fw.state is not None)
    w = Window(cell)
    killed: dict[str, Any] = {}
    it0 = fw.state.iterations if fw.state else -1

    def kill_on_save(st: persistence.LearnedState) -> None:
        if not killed and st.iterations > it0:
            h.mon.restart_pending = True
            killed["code"] = cell.ctl.kill9()         # right after a boundary's save: nothing learned is unsaved
            killed["iterations"] = st.iterations
            killed["data"] = fw.data
    fw.on_change = kill_on_save
    h.run_until(lambda: bool(killed), h.revs(2))
    fw.on_change = None
    before = killed.get("iterations", -1)
    sup_check(cell, r, "controller killed (SIGKILL) mid-run", killed.get("code") == -signal.SIGKILL,
              f"{killed.get('code')}" if killed else f"no new save in {h.revs(2):.0f} s (learning stopped?)")
    if not killed:
        fw.close()
        w.output_checks(r)
        r.seconds = time.monotonic() - t0
        return [r.finish()]
    learned_diag = learned(h.last_diag())
    r.check("the file holds all that was learned", 0 <= learned_diag <= before,
            f"diagnostics {learned_diag}, file {before}")
    h.run_samples(down_samples, timeout=down_samples * cell.params["resend_timeout"] * 4 + 5.0)
    try:
        st = persistence.load(path, _fingerprint())
        intact = st.iterations == before and Path(path).read_bytes() == killed.get("data")
    except (persistence.PersistenceError, OSError) as exc:
        intact = False
        r.notes["file intact after the kill"] = str(exc)
    r.check("file intact after the kill (loads, unchanged)", intact)
    cell.restart_controller()
    d1 = h.diag(timeout=6.0, pred=lambda d: bool(d.get("persistence")) or dval(d, "samples") > 0)
    note = (d1 or {}).get("persistence", "")
    m = re.search(r"resumed (\d+) learned iterations", note)
    loaded = int(m.group(1)) if m else 0
    r.iterations_lost = before - loaded if before >= 0 else None
    r.check("restarted controller resumed from the last saved iteration", loaded == before > 0,
            f"saved {before}, loaded {loaded}: {note!r}")
    r.check("learned_iterations continues from it", learned(d1) >= before, f"{learned(d1)}")
    t_restart = time.monotonic()
    rms = rms_after(h, t_restart, skip=1, take=1)
    h.run_until(lambda: fw.state is not None and fw.state.iterations > before, h.revs(2))
    sup_check(cell, r, "saving resumes after the restart", fw.state is not None and fw.state.iterations > before,
              f"{fw.state.iterations if fw.state else None}")
    first = unlearned_rms(h)
    sup_check(cell, r, "the next iterations track with the kept learned signal", bool(rms) and rms[0] < 0.5 * first,
              f"e_rms {rms} nm after the restart vs {first:.1f} nm unlearned")
    fw.close()
    r.check("file loadable at every check", fw.corrupt == 0 and fw.checks > 10,
            f"{fw.corrupt} corrupt of {fw.checks}: {fw.errors}")
    step = h.mon.restart_steps[-1] if h.mon.restart_steps else None
    r.kept.update(saved_iterations_at_kill=before, loaded_at_restart=loaded, file_checks=fw.checks,
                  file_corrupt=fw.corrupt, e_rms_after_restart_nm=[round(x, 2) for x in rms],
                  unlearned_e_rms_nm=round(first, 2),
                  first_step_of_restarted_controller_V=round(step, 4) if step is not None else None)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"killed after save of iteration {before}, restart loaded {loaded} (lost {r.iterations_lost}); "
                 f"file loadable at all {fw.checks} checks; e_rms after restart {[round(x, 1) for x in rms]} nm "
                 f"(unlearned {first:.0f})")
    return [r.finish()]


def fault_restart_after_path_switch(cell: Cell, phase: float = 1.0, limit_nm: float = 1000.0) -> list[FaultResult]:
    """The supervisor switches the tool path, then the controller is SIGKILLed and restarted: the new process
    tracks the switched path from its first sample (issue 10: it tracked its configured path for a revolution,
    13 um rms for ``phase`` 1 rad, every status OK, while the supervisor measured the switched one)."""
    from std_msgs.msg import String

    from ..ros import qos
    h = cell.h
    r = FaultResult("killed controller after a tool-path switch (restarts on the supervisor's path)")
    t0 = time.monotonic()
    w = Window(cell)
    pub = h.node.create_publisher(String, f"/{cell.namespace}/tool_path", qos.QOS_LATCHED)
    try:
        pub.publish(String(data=f"phase: {phase}"))
        t_switch = time.monotonic()
        before = rms_after(h, t_switch, skip=2, take=1)      # (the switch comes at the index after the next)
        r.check("the supervisor switched the path and the cell tracks it", bool(before) and before[0] < limit_nm,
                f"e_rms {before} nm in the switch's iteration")
        code = cell.ctl.kill9()
        r.check("controller killed (SIGKILL)", code == -signal.SIGKILL, f"exit {code}")
        cell.restart_controller()
        t_restart = time.monotonic()
        after = rms_after(h, t_restart, skip=0, take=2)
        d = h.diag(timeout=6.0, pred=lambda d: dval(d, "samples") > 0) or {}
        r.check(f"the restart's iteration and the next track the switched path (< {limit_nm:g} nm rms)",
                len(after) == 2 and max(after) < limit_nm, f"e_rms {after} nm")
        r.check("the restarted controller took the supervisor's path", dval(d, "announced_path_from") >= 0,
                f"announced_path_from {d.get('announced_path_from')}, switched at once "
                f"{d.get('tool_paths_switched_at_once', 0)}, start waits {d.get('start_waits', 0)}")
        pub.publish(String(data="phase: 0.0"))       # the configured path again, for the cases after this one
        back = rms_after(h, time.monotonic(), skip=2, take=1)
        r.kept.update(e_rms_before_kill_nm=before, e_rms_after_restart_nm=[round(x, 2) for x in after],
                      e_rms_back_on_the_configured_path_nm=back)
        r.details = f"e_rms after the switch {before} nm, after the restart {[round(x, 1) for x in after]} nm"
    finally:
        h.node.destroy_publisher(pub)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    return [r.finish()]


def fault_stalled_supervisor(cell: Cell, stall_s: float = 2.0) -> list[FaultResult]:
    """SIGSTOP the supervisor for ``stall_s``, then SIGCONT.

    In lockstep the supervisor is an acknowledger (``progress`` topic): the simulator runs at
    most ``lockstep.ack_window`` samples ahead of it, so a stalled supervisor holds the cell
    (its view stays complete, nothing is lost) and the cell goes on when it resumes.
    """
    h = cell.h
    r = FaultResult(f"stalled supervisor (SIGSTOP {stall_s:.0f} s, SIGCONT): the cell holds, nothing lost")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    window = int(cell.params["lockstep.ack_window"]) + int(cell.params["lockstep.ack_every"])
    n_m = len(h.mon.metrics)
    h.run_until(lambda: len(h.mon.metrics) > n_m, h.revs(1))     # just after an index (and its announcement)
    w = Window(cell)
    sup.signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    rec0 = h.relay.received
    h.run_until(lambda: time.monotonic() - t_stop >= stall_s, stall_s + 1.0)
    ran = h.relay.received - rec0
    d1 = h.diag()
    sup.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    r.check("cell held within the credit window while the supervisor was stopped", ran <= window + 50,
            f"{ran} samples during the stall (window {window})")
    r.check("no fault latched during the stall", state(d1) in ("OK", "WAITING"), f"{state(d1)}")
    learned_stall = learned(d1)
    h.run_until(lambda: len(h.metrics_after(t_cont)) >= 2 and learned(h.last_diag()) > learned_stall,
                h.revs(3, margin=8.0))
    d2 = h.last_diag()
    after = h.metrics_after(t_cont)
    full = [m for m in after if m.get("samples", 0) >= int(cell.params["samples_per_iteration"]) - 1]
    r.check(SUPERVISOR_RECOVERS, len(after) >= 2 and learned(d2) > learned_stall,
            f"{len(after)} metrics after SIGCONT, learned {learned_stall} -> {learned(d2)}")
    r.check("no sample lost by the supervisor", len(full) == len(after),
            f"samples per iteration after SIGCONT: {[int(m.get('samples', 0)) for m in after]}")
    r.check("no fault latched", state(d2) == "OK", f"{state(d2)}")
    r.kept.update(stalled_s=round(t_cont - t_stop, 2), samples_while_stalled=ran, learned_after=learned(d2))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = (f"stopped {t_cont - t_stop:.1f} s: {ran} samples ran (window {window}), then "
                 f"learned {learned_stall} -> {learned(d2)} after SIGCONT")
    return [r.finish()]


def fault_killed_supervisor(cell: Cell, down_boundaries: int = 2) -> list[FaultResult]:
    """SIGKILL the supervisor, run without it, restart it: learning stops, then resumes."""
    h = cell.h
    r = FaultResult("killed supervisor (SIGKILL, restart)")
    t0 = time.monotonic()
    sup = cell["supervisor"]
    n_m = len(h.mon.metrics)
    h.run_until(lambda: len(h.mon.metrics) > n_m, h.revs(1))     # just after an index (and its announcement)
    w = Window(cell)
    n_out0 = len(h.mon.u)
    code = sup.kill9()
    learned0 = learned(h.diag())             # fresh: includes the index just passed
    r.check("supervisor killed", code == -signal.SIGKILL, f"exit {code}")
    t_kill = time.monotonic()
    # in lockstep the cell holds until DDS drops the dead participant (its progress publisher leaves the
    # graph: Fast DDS's lease, up to ~20 s), then runs on without the acknowledger
    h.wait_revolutions(down_boundaries, timeout=h.revs(down_boundaries) + 45.0)
    r.kept.update(held_s=round(time.monotonic() - t_kill - down_boundaries * h.rev_s, 1))
    d1 = h.diag() or h.diag(timeout=60.0)    # (the 1 Hz status was seen > 10 s late at load 10-20)
    learned_down = learned(d1)
    r.check("controller kept controlling without the supervisor", len(h.mon.u) - n_out0 > 1000)
    r.check(NO_ANNOUNCEMENT, learned_down - learned0 <= 1, f"{learned0} -> {learned_down} without the supervisor")
    t_restart = time.monotonic()
    sup.start()
    # the new supervisor announces iteration 0 at start, then 1, 2 at the next indexes: by its second
    # metrics, the controller must have learned again
    # (the new process's start-up takes 1-10 s by load; the wait goes on while the cell advances)
    h.run_while_advancing(lambda: len(h.metrics_after(t_restart)) >= 2, h.revs(2, margin=8.0))
    # (a status that shows it: 1 Hz, late by seconds on a busy host)
    h.run_until(lambda: learned(h.last_diag()) > learned_down, 60.0)
    d2 = h.last_diag()
    r.check("metrics continue after the restart", len(h.metrics_after(t_restart)) >= 1)
    r.check(SUPERVISOR_RESTART, learned(d2) > learned_down,
            f"learned {learned_down} -> {learned(d2)} by the new supervisor's 2nd iteration "
            "(it counts from iteration 0 again)")
    r.check("no fault latched", state(d2) == "OK")
    r.kept.update(learned_before=learned0, learned_without_supervisor=learned_down, learned_after=learned(d2),
                  metrics_after_restart=len(h.metrics_after(t_restart)))
    w.output_checks(r, ("controller", "simulator", "supervisor"))
    r.seconds = time.monotonic() - t0
    r.details = f"learned {learned0} -> {learned_down} (no supervisor) -> {learned(d2)} (restarted)"
    return [r.finish()]


# -- the operator's transitions (issue 9: recovery that works, a status that tells the truth) -----------------
def fault_deactivate_activate(cell: Cell) -> list[FaultResult]:
    """``ros2 lifecycle set controller deactivate``, then ``activate``: the output ramps to the safe voltage and
    the status says so; once active again it tracks (no latched stale / missing-samples fault), and the
    lifecycle state and /diagnostics never disagree about whether the output is on."""
    h = cell.h
    safe = cell.params["safety.safe_voltage"]
    r = FaultResult("lifecycle deactivate, then activate (re-entry, no latched fault, honest status)")
    t0 = time.monotonic()
    ensure_ok(cell, r.name)
    w = Window(cell)
    rms_before = settle(h)
    d0 = h.diag()
    learned0 = learned(d0)
    n_diag0 = len(h.mon.diags)
    t_ev = time.monotonic()
    r.check("deactivate accepted", h.lifecycle("controller", "deactivate"))
    r.check("lifecycle state inactive", h.lifecycle_state("controller") == "inactive")
    d1 = h.diag(pred=lambda d: d.get("active") == "False")
    r.check("/diagnostics: inactive, output off", d1 is not None and d1.get("output_on") == "False",
            f"{(d1 or {}).get('active')} / {(d1 or {}).get('output_on')}")

    def at_safe() -> bool:
        last = h.mon.u[-200:]
        return len(last) == 200 and all(u == safe for u in last)
    r.check("output ramped to the safe voltage while inactive", h.run_until(at_safe, h.revs(1)),
            f"last {list(h.mon.u[-3:])}")
    h.run_samples(int(0.5 * cell.params["samples_per_iteration"]), timeout=h.revs(1))   # stamps go on meanwhile
    t_act = time.monotonic()
    r.check("activate accepted", h.lifecycle("controller", "activate"))
    r.check("lifecycle state active", h.lifecycle_state("controller") == "active")
    d2 = h.diag(after=t_act, pred=lambda d: d.get("active") == "True")
    r.check("no fault latched by the reactivation (stale / missing samples)", state(d2) in ("OK", "WAITING")
            and dval(d2, "faults") == dval(d0, "faults"), f"{state(d2)} {(d2 or {}).get('fault_reason', '')}")
    r.check("/diagnostics: active, output on", d2 is not None and d2.get("output_on") == "True",
            f"{(d2 or {}).get('output_on')}")
    rms = tracking_checks(cell, r, t_act, rms_before)
    h.run_until(lambda: learned(h.last_diag()) > learned0, h.revs(3))
    sup_check(cell, r, "learning resumes after the reactivation", learned(h.last_diag()) > learned0,
              f"{learned0} -> {learned(h.last_diag())}")
    honest = [d for _, d in h.mon.diags[n_diag0:]]
    liars = [d for d in honest if not status_honest(d)]
    r.check("every status honest (output_on = active and not faulted)", not liars,
            f"{[(d.get('active'), d.get('state'), d.get('output_on')) for d in liars[:3]]}")
    r.kept.update(statuses=len(honest), learned_before=learned0, learned_after=learned(h.last_diag()),
                  reentries=dval(h.last_diag(), "reentries"), t_inactive_s=round(t_act - t_ev, 2))
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"inactive {t_act - t_ev:.1f} s at {safe} V, active again: {state(d2)}; e_rms {rms_before:.1f} -> "
                 f"{[round(x, 1) for x in rms]} nm")
    return [r.finish()]


def fault_reset_while_spindle_stopped(cell: Cell) -> list[FaultResult]:
    """``~/reset_fault`` while the spindle still stands is refused with the reason (the fault stays latched, the
    output at the safe voltage); once the spindle runs again the reset is accepted and tracking comes back."""
    h = cell.h
    safe = cell.params["safety.safe_voltage"]
    rpm = cell.params["spindle.rpm"]
    r = FaultResult("reset_fault while the spindle stands: refused")
    t0 = time.monotonic()
    ensure_ok(cell, r.name)
    w = Window(cell)
    rms_before = settle(h)
    learned0 = learned(h.diag())
    res = h.set_parameter("simulator", "spindle.rpm", 0.0)
    r.check("spindle stopped (SetParameters accepted)", res.successful, res.reason)
    refusal: dict[str, str] = {}

    def at_safe() -> bool:
        last = h.mon.u[-200:]
        return len(last) == 200 and all(u == safe for u in last)

    def refused_then_restart() -> None:
        h.run_until(at_safe, h.revs(1))
        res1 = h.trigger("controller/reset_fault")
        refusal["message"] = res1.message
        r.check("reset_fault refused while the spindle stands", not res1.success, res1.message)
        r.check("the refusal names the cause (spindle)", "spindle" in res1.message, res1.message)
        h.run_samples(int(0.2 * cell.params["samples_per_iteration"]), timeout=h.revs(1))
        d = h.diag()
        r.check("still latched after the refused reset", state(d) == "FAULT" and level(d) == 2, f"{state(d)}")
        r.check("output still at the safe voltage", at_safe(), f"last {list(h.mon.u[-3:])}")
        r.check("status honest: output off", status_honest(d) and (d or {}).get("output_on") == "False",
                f"{(d or {}).get('output_on')}")
        res2 = h.set_parameter("simulator", "spindle.rpm", rpm)
        r.check("spindle restarted", res2.successful, res2.reason)
    reason = latched_fault_checks(cell, r, learned0, ("spindle stopped",), None, refused_then_restart)
    rms = tracking_checks(cell, r, time.monotonic(), rms_before)
    r.kept.update(refusal=refusal.get("message", ""), fault_reason=reason)
    w.output_checks(r)
    r.seconds = time.monotonic() - t0
    r.details = (f"refused: '{refusal.get('message', '')[:60]}'; after the spindle ran and the reset: e_rms "
                 f"{[round(x, 1) for x in rms]} nm")
    return [r.finish()]
