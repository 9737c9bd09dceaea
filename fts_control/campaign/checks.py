"""What a fault's result is and the checks and waits every fault shares.

:class:`FaultResult` records what was injected, the checks (survived = all passed), the bad
inputs tried and what was kept.  :class:`Window` holds the monitor's and the relay's counters
from the start of a fault and adds the checks of every fault (outputs in range and within the
slew limit, eta_hat bounded, nodes alive).  :func:`latched_fault_checks` is the sequence of a
fault that must latch (ERROR, frozen learning, safe voltage, reset, resumption);
:class:`FileWatch` reads the learned-signal file between messages.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from ..core import persistence
from .harness import Harness, dval
from .monitor import ERROR_LEVEL
from .processes import Cell

#: a check that needs the supervisor; when it fails while the supervisor is alive but silent, this one fails
SUPERVISOR_RECOVERS = "supervisor recovers after SIGCONT (metrics and announcements continue)"


@dataclass
class FaultResult:
    name: str
    injected: bool = True
    survived: bool = False
    bad_inputs: int = 0
    details: str = ""
    checks: dict[str, bool] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    kept: dict[str, Any] = field(default_factory=dict)
    out_of_range_outputs: int = 0
    slew_violations: int = 0
    iterations_lost: int | None = None
    seconds: float = 0.0

    def check(self, name: str, ok: bool, note: str = "") -> bool:
        self.checks[name] = bool(ok)
        if not ok:
            self.notes[name] = note
        return bool(ok)

    def finish(self) -> FaultResult:
        self.survived = self.injected and bool(self.checks) and all(self.checks.values())
        return self

    @property
    def failed(self) -> list[str]:
        return [k for k, v in self.checks.items() if not v]

    def failure_text(self) -> str:
        return "; ".join(f"FAILED {k}" + (f" ({self.notes[k]})" if self.notes.get(k) else "") for k in self.failed)

    def as_dict(self) -> dict:
        return {"name": self.name, "injected": self.injected, "survived": self.survived,
                "bad_inputs": self.bad_inputs, "details": self.details, "checks": self.checks,
                "failed": {k: self.notes.get(k, "") for k in self.failed}, "kept": self.kept,
                "out_of_range_outputs": self.out_of_range_outputs, "slew_violations": self.slew_violations,
                "iterations_lost": self.iterations_lost, "seconds": round(self.seconds, 2)}


class Window:
    """Counters of the monitor and the relay from the start of a fault."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.t0 = time.monotonic()
        self.mon0 = cell.h.mon.snapshot()
        self.relay0 = cell.h.relay.snapshot()
        self.viol0 = len(cell.h.mon.violations)

    def delta(self, key: str) -> int:
        return self.cell.h.mon.snapshot()[key] - self.mon0[key]

    def relay_delta(self, key: str) -> int:
        return self.cell.h.relay.snapshot()[key] - self.relay0[key]

    def bad_delta(self) -> dict[str, int]:
        old = self.relay0["bad"]
        return {k: v - old.get(k, 0) for k, v in self.cell.h.relay.bad.items() if v - old.get(k, 0)}

    def output_checks(self, r: FaultResult, alive: Iterable[str] = ("controller", "simulator")) -> None:
        """The checks of every fault: outputs in range and within the slew limit, eta_hat bounded, nodes alive."""
        h = self.cell.h
        oor, slew = self.delta("out_of_range"), self.delta("slew_violations")
        r.out_of_range_outputs += oor
        r.slew_violations += slew
        r.kept["outputs_checked"] = self.delta("outputs")
        r.kept["largest_step_V"] = round(h.mon.max_step, 6)
        news = "; ".join(h.mon.violations[self.viol0:][:3])
        r.check("outputs finite and within [u_min, u_max]", oor == 0, news)
        r.check("output steps within the slew limit", slew == 0, news)
        r.check("eta_hat <= asmc.eta_max, u_ILC finite",
                self.delta("eta_violations") == 0 and self.delta("uilc_nonfinite") == 0,
                f"largest eta_hat {h.mon.eta_max_seen}")
        r.kept["eta_hat_max"] = h.mon.eta_max_seen
        for n in alive:
            p = self.cell.procs.get(n)
            if p is not None:
                r.check(f"{n} alive", p.alive(), f"exit code {p.returncode()}: {tail(p.log(), 200)}")

    def hold_checks(self, r: FaultResult, timeout: float = 10.0) -> None:
        """Every hold command the relay sent was recognised as a hold, none taken for the controller's."""
        h = self.cell.h
        sent = self.relay_delta("held_commands")
        h.run_until(lambda: self.delta("holds_seen") >= sent, timeout)
        seen = self.delta("holds_seen")
        r.kept.update(holds_sent=sent, holds_recognised=seen)
        r.check("every relay hold recognised (none checked as a controller command)", seen == sent,
                f"{seen} of {sent} holds recognised")


def tail(text: str, n: int) -> str:
    return " ".join(text.split())[-n:]


def level(d: dict | None) -> int:
    return int(d["_level"]) if d else -1


def learned(d: dict | None) -> int:
    return int(dval(d, "learned_iterations", -1))


def state(d: dict | None) -> str | None:
    return d.get("state") if d else None


def sup_check(cell: Cell, r: FaultResult, name: str, ok: bool, note: str = "") -> bool:
    """A check that needs the supervisor's announcements or metrics: when it fails while the supervisor is
    alive but silent (its status timer starved under load), it is recorded as the supervisor's failure."""
    silent = cell.h.supervisor_silent_s()
    sup = cell.procs.get("supervisor")
    if not ok and sup is not None and sup.alive() and silent > max(3.0, 1.5 * cell.h.rev_s):
        return r.check(SUPERVISOR_RECOVERS, False, f"{name}: the supervisor is alive but silent for {silent:.0f} s")
    return r.check(name, ok, note)


def ensure_ok(cell: Cell, what: str) -> None:
    """Before a fault: a fault not injected by it (a stall of the host on a wall-clock cell, or left by an
    earlier case that failed) is reset (noted in ``cell.notes``)."""
    d = cell.h.diag() or cell.h.last_diag()         # (no fresh status in time: the last one says it)
    if state(d) == "FAULT":
        cell.notes.append(f"before {what}: reset a fault not injected: {d.get('fault_reason')}")
        cell.h.trigger("controller/reset_fault")
        cell.h.diag(pred=lambda d: state(d) == "OK")


def rms_after(h: Harness, t: float, skip: int = 0, take: int = 1, timeout: float | None = None) -> list[float]:
    """e_rms_nm of the iterations the supervisor reported after monotonic time t (skipping ``skip``)."""
    h.run_while_advancing(lambda: len(h.metrics_after(t)) >= skip + take, timeout or h.revs(skip + take + 1))
    return [m["e_rms_nm"] for m in h.metrics_after(t)[skip:skip + take]]


def unlearned_rms(h: Harness) -> float:
    return h.mon.metrics[0][1]["e_rms_nm"] if h.mon.metrics else math.inf


def warm_up(cell: Cell, iterations: int = 2, timeout: float | None = None, resets: int = 2) -> None:
    """Run until the supervisor measured ``iterations`` and the controller learned at least iterations - 1.

    A watchdog fault latched while the cell starts up (a wall-clock watchdog of 50 ms on a busy
    host: discovery, first messages) is reset, as an operator would, at most ``resets`` times;
    the reasons are kept in ``cell.notes``.
    """
    h = cell.h
    t0 = time.monotonic()

    def left() -> float:
        # (default: as long as the cell takes for iterations + 2 revolutions at its measured pace, at least 45 s)
        limit = timeout if timeout is not None else max(45.0, h.revs(iterations + 2, margin=10.0))
        return t0 + limit - time.monotonic()
    while True:
        ok = h.run_until(lambda: (len(h.mon.metrics) >= iterations and learned(h.last_diag()) >= iterations - 1)
                         or state(h.last_diag()) == "FAULT" or left() < 0.0, max(left(), 0.0) + 300.0)
        d = h.last_diag()
        if ok and state(d) == "FAULT" and resets > 0:
            resets -= 1
            cell.notes.append(f"start-up fault reset: {d.get('fault_reason')}")
            h.trigger("controller/reset_fault")
            h.diag(pred=lambda d: state(d) != "FAULT")
            continue
        break
    if not (len(h.mon.metrics) >= iterations and learned(h.last_diag()) >= iterations - 1):
        raise RuntimeError(f"warm-up: {len(h.mon.metrics)} iterations measured, learned "
                           f"{learned(h.last_diag())}, state {state(h.last_diag())}")


def settle(h: Harness, fraction: float = 0.35, max_revs: int = 6) -> float:
    """Wait (at most max_revs iterations) until the last iteration tracks well; its e_rms (nm)."""
    limit = fraction * unlearned_rms(h)
    h.run_until(lambda: bool(h.mon.metrics) and h.mon.metrics[-1][1]["e_rms_nm"] < limit, h.revs(max_revs))
    return h.mon.metrics[-1][1]["e_rms_nm"] if h.mon.metrics else math.inf


class FileWatch:
    """Reads the learned-signal file every few ms: is it loadable at every instant?"""

    def __init__(self, h: Harness, path: str, period: float = 0.005) -> None:
        self.path = Path(path)
        self.checks = 0
        self.corrupt = 0
        self.errors: list[str] = []
        self.data: bytes | None = None
        self.state: persistence.LearnedState | None = None
        self.on_change: Callable[[persistence.LearnedState], None] | None = None
        self._h = h
        self._poller = h.add_poller(self.poll, period)

    def poll(self) -> None:
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return
        self.checks += 1
        if data == self.data:
            return
        try:
            st = persistence.decode(data, str(self.path))
        except persistence.PersistenceError as exc:
            self.corrupt += 1
            if len(self.errors) < 5:
                self.errors.append(str(exc))
            return
        self.data, self.state = data, st
        if self.on_change is not None:
            self.on_change(st)

    def close(self) -> None:
        self._h.remove_poller(self._poller)


def host_stall_fault(cell: Cell, since: float, timeout: float) -> str:
    """The reason of a latched "stale" fault that a stall of the host explains ("" if none): since monotonic
    ``since`` the controller really went longer than ``timeout`` without a sample (:attr:`Monitor.stalls`)."""
    d = cell.h.last_diag()
    reason = (d or {}).get("fault_reason", "")
    if state(d) == "FAULT" and "stale" in reason and cell.h.mon.longest_stall(since) > timeout:
        return reason
    return ""


def reset_host_stalls(cell: Cell, r: FaultResult, since: float, timeout: float | None, resets: int = 3) -> float:
    """On a wall-clock cell: reset a fault a host stall latched after ``since`` (noted in ``r.kept``, at most
    ``resets`` times); returns the time to judge from next.  ``timeout`` None: nothing is reset."""
    if timeout is None:
        return since
    n = len(r.kept.setdefault("host_stall_resets", []))
    why = host_stall_fault(cell, since, timeout)
    if why and n < resets:
        r.kept["host_stall_resets"].append(why)
        cell.notes.append(f"{r.name}: reset a fault a host stall latched: {why}")
        t = time.monotonic()
        cell.h.trigger("controller/reset_fault")
        cell.h.diag(pred=lambda d: state(d) != "FAULT")
        return t
    return since


def latched_fault_checks(cell: Cell, r: FaultResult, learned0: int, words: tuple[str, ...],
                         fw: FileWatch | None = None, before_reset: Callable[[], None] | None = None,
                         stall_timeout: float | None = None) -> str:
    """ERROR naming the fault; latched; learning frozen; output at the safe voltage; ~/reset_fault; resumes.

    What is frozen is what the controller held when the fault latched (the first ERROR status):
    a boundary just before the trip may still have learned (``learned0`` is from before the fault).
    ``stall_timeout`` (a wall-clock cell's watchdog): after the reset, a "stale" fault that a stall of
    the host explains (:func:`host_stall_fault`) is reset again, noted, and the resumption judged after it.
    """
    h = cell.h
    safe = cell.params["safety.safe_voltage"]
    # (the trip comes with the cell's stamps: on a busy host a lockstep revolution takes up to a minute)
    d1 = h.diag(timeout=max(6.0, h.revs(1)), pred=lambda d: level(d) == ERROR_LEVEL)
    reason = (d1 or {}).get("fault_reason", "")
    r.check("ERROR on /diagnostics naming the fault", d1 is not None and any(wd in reason for wd in words),
            f"{reason or state(h.last_diag())}")
    if d1 is not None:
        r.kept["learned_before_fault"] = learned0
        learned0 = learned(d1)
    saved0 = None
    if fw is not None:
        # a save submitted just before the trip reaches the disk: a status newer than the trip's shows it done
        h.diag(after=time.monotonic(), timeout=2.0)
        fw.poll()
        saved0 = fw.data
    if before_reset is not None:
        before_reset()
    # good samples flow again (0.4 revolution of them): the fault stays latched
    h.run_samples(int(0.4 * cell.params["samples_per_iteration"]), timeout=h.revs(1))
    d2 = h.diag()
    r.check("stays latched (ERROR) until reset", level(d2) == ERROR_LEVEL and state(d2) == "FAULT",
            f"{state(d2)}")
    r.check("learning and eta_hat frozen while faulted", learned(d2) == learned0
            and (d2 or {}).get("learning") == "False", f"learned {learned0} -> {learned(d2)}")
    last = list(h.mon.u[-200:])
    r.check("output ramped to the safe voltage and held there", len(last) == 200
            and all(u == safe for u in last), f"last outputs {last[-3:]}")
    if fw is not None:
        fw.poll()
        r.check("saved learning unchanged while faulted", fw.data == saved0)
    i_reset = len(h.mon.u)
    res = h.trigger("controller/reset_fault")
    r.check("~/reset_fault clears it", res.success, res.message)
    t_reset = time.monotonic()
    d3 = h.diag(pred=lambda d: state(d) == "OK")          # (WAITING until the first sample after the reset)
    if d3 is None and stall_timeout is not None:
        t_reset = reset_host_stalls(cell, r, t_reset, stall_timeout)
        d3 = h.diag(pred=lambda d: state(d) == "OK")
    r.check("state OK after the reset", state(d3) == "OK", f"{state(h.last_diag())}")
    # learning resumes after the first boundary (the restart transient is not learned)
    resets = 4
    for _ in range(resets + 1):
        h.run_while_advancing(lambda t=t_reset: learned(h.last_diag()) > learned0 or bool(
            stall_timeout is not None and host_stall_fault(cell, t, stall_timeout)), h.revs(3))
        t_next = reset_host_stalls(cell, r, t_reset, stall_timeout, resets)
        if t_next == t_reset:
            break
        t_reset = t_next
    d4 = h.last_diag()
    # a wall-clock cell on a host that stalls longer than its watchdog in every iteration cannot learn: each
    # of those faults was a correct alarm (measured), so that is the host's verdict, not a failure to resume
    stalled_out = (stall_timeout is not None and len(r.kept.get("host_stall_resets", [])) >= resets
                   and bool(host_stall_fault(cell, t_reset, stall_timeout)))
    if stalled_out:
        r.kept["learning_not_judged"] = f"{resets} host stalls > {stall_timeout:g} s cut every iteration"
    sup_check(cell, r, "learning resumes after the reset", learned(d4) > learned0 or stalled_out,
              f"{learned0} -> {learned(d4)}, state {state(d4)} {(d4 or {}).get('fault_reason', '')}, "
              f"faults {(d4 or {}).get('faults')}, boundaries {(d4 or {}).get('boundaries')}, skipped "
              f"{(d4 or {}).get('skipped_boundaries')} ({(d4 or {}).get('last_skip', '')}), unlearned late "
              f"{(d4 or {}).get('unlearned_late_iterations')}, {time.monotonic() - t_reset:.1f} s after the reset")
    r.check("control resumes (the output leaves the safe voltage)",
            any(u != safe for u in h.mon.u[i_reset:]))
    r.kept.update(fault_reason=reason, learned_before=learned0, learned_while_faulted=learned(d2),
                  learned_after_reset=learned(d4))
    return reason


#: tracking after an event is back when an iteration is within this factor of the one before it (+ margin):
#: issue 9's recovery criterion (2x, within 2 iterations); the margin covers the few-nm floor of a learned run
RECOVERY_FACTOR = 2.0
RECOVERY_MARGIN_NM = 10.0
NOT_SILENT = "no iteration off track while the controller said OK (silent runaway)"


def tracking_checks(cell: Cell, r: FaultResult, t_event: float, rms_before: float, iterations: int = 2) -> list[float]:
    """Tracking judged by the supervisor's measurement after an event at monotonic ``t_event``.

    The iteration in progress at the event is skipped; one of the next ``iterations`` must be within
    RECOVERY_FACTOR x ``rms_before`` + RECOVERY_MARGIN_NM; and no iteration since the event may have run
    away (e_rms > RUNAWAY_E_RMS_NM) while every status said OK.  Returns those iterations' e_rms, nm.
    """
    h = cell.h
    rms = rms_after(h, t_event, skip=1, take=iterations)
    limit = RECOVERY_FACTOR * rms_before + RECOVERY_MARGIN_NM
    sup_check(cell, r, f"tracking back within {iterations} iterations (<= {RECOVERY_FACTOR:g} x before + "
              f"{RECOVERY_MARGIN_NM:g} nm)", bool(rms) and min(rms) <= limit,
              f"e_rms {[round(x, 1) for x in rms]} nm, before {rms_before:.1f}, limit {limit:.1f}")
    r.kept.update(e_rms_before_nm=round(rms_before, 2), e_rms_after_nm=[round(x, 2) for x in rms])
    no_silent_runaway(cell, r, t_event)
    return rms


def no_silent_runaway(cell: Cell, r: FaultResult, t_event: float) -> None:
    """No iteration that ended after ``t_event`` ran away while the controller said OK (each judged once a
    status after it has come)."""
    h = cell.h
    if h.mon.metrics:
        h.diag(after=h.mon.metrics[-1][0], timeout=10.0)
    bad = [x for x in h.mon.silent_runaways() if x["t"] >= t_event]
    r.kept["silent_runaways"] = len(bad)
    r.check(NOT_SILENT, not bad, f"{bad[:3]}")


def status_honest(d: dict | None) -> bool:
    """/diagnostics agrees with itself about the output: on exactly when active and not faulted."""
    if d is None:
        return True
    return d.get("output_on") == str(d.get("active") == "True" and d.get("state") != "FAULT")
