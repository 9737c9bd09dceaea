"""The campaign: every fault of the list, in order, on two cells; the results and their totals.

The events of issue 9 (a short open-loop gap near a peak, live ``u_max`` and ``smc.k_n`` changes,
lifecycle deactivate / activate, ``reset_fault`` while the spindle stands) are faults of cell A like
the others; each is judged by the supervisor's measured tracking (back within 2 iterations) and by
:data:`~fts_control.campaign.checks.NOT_SILENT` (no iteration off track without a fault on /diagnostics).

:func:`run_campaign` runs the managed-start and learned-file faults (lone controller processes),
then the faults while running on cell A (lockstep, sample-time watchdog, persistence; started on
a corrupt learned-signal file), then the stream stopping on cell B (lockstep, wall-clock
watchdog).  :class:`Campaign` keeps every :class:`~fts_control.campaign.checks.FaultResult`, the
silent runaways of both cells (:meth:`~fts_control.campaign.monitor.Monitor.silent_runaways`) and
the totals the report prints.

Why lockstep: free-running at 10 kHz (``mode:=free_running``, watchdog on the wall clock) does
not run on a 2-core host: the controller answers late, loses samples from its queue and latches
"missing samples" / "stale" within 1-2 s without any fault injected (measured, also at 5 kHz).
:class:`~fts_control.campaign.processes.Cell` still takes ``mode="free_running"``
(``fault_dropped_samples`` then just drops); the campaign runs the wall-clock watchdog on a
lockstep cell instead (``time_base="wall"``: the encoder stream stops).
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .cases_inputs import (
    fault_bad_encoder_input,
    fault_corrupt_spindle,
    fault_dropped_samples,
    fault_gap_at_peak,
    fault_live_change,
    fault_parameter_out_of_range,
    fault_samples_stop,
    fault_spindle_stop,
)
from .cases_lifecycle import (
    check_refused_file,
    corrupt_learned_file,
    fault_deactivate_activate,
    fault_killed_controller,
    fault_killed_supervisor,
    fault_managed_start,
    fault_mismatched_learned_file,
    fault_reset_while_spindle_stopped,
    fault_restart_after_path_switch,
    fault_stalled_supervisor,
    nominal_params,
    quarantined,
)
from .checks import FaultResult, warm_up
from .monitor import RUNAWAY_E_RMS_NM
from .processes import WALL_WATCHDOG, Cell, isolated_env


@dataclass
class Campaign:
    results: list[FaultResult] = field(default_factory=list)
    seconds: float = 0.0
    #: iterations whose e_rms exceeded RUNAWAY_E_RMS_NM while the controller reported OK, by cell
    runaways: list[dict] = field(default_factory=list)
    runaway_limit_nm: float = RUNAWAY_E_RMS_NM

    def add(self, rs: list[FaultResult], log: Callable[[str], None] | None = None) -> None:
        self.results.extend(rs)
        if log is not None:
            for r in rs:
                log(format_row(r))

    def add_runaways(self, label: str, cell: Cell) -> None:
        if cell.h is not None:
            self.runaways += [{"cell": label, **it} for it in cell.h.mon.silent_runaways(self.runaway_limit_nm)]

    def totals(self) -> dict:
        inj = [r for r in self.results if r.injected]
        lost = [r.iterations_lost for r in self.results if r.iterations_lost is not None]
        return {"faults_injected": len(inj), "faults_survived": sum(r.survived for r in inj),
                "bad_inputs": sum(r.bad_inputs for r in self.results),
                "out_of_range_outputs": sum(r.out_of_range_outputs for r in self.results),
                "iterations_lost": sum(lost) if lost else None,
                "slew_violations": sum(r.slew_violations for r in self.results),
                "silent_runaways": len(self.runaways),
                "not_survived": [r.name for r in inj if not r.survived],
                "seconds": round(self.seconds, 1)}


HEADER = f"{'fault':<64} {'inj':>3} {'surv':>4} {'bad':>5}  detail"


def format_row(r: FaultResult) -> str:
    text = r.details + (("; " if r.details else "") + r.failure_text() if r.failed else "")
    return f"{r.name[:64]:<64} {'yes' if r.injected else 'no':>3} {'yes' if r.survived else 'NO':>4} " \
           f"{r.bad_inputs:>5}  {text}"


def _guard(name: str, fn: Callable[[], list[FaultResult]]) -> list[FaultResult]:
    """Run one fault; an exception of the campaign machinery makes it a fault not survived (the campaign goes on)."""
    t0 = time.monotonic()
    try:
        return fn()
    except Exception as exc:
        r = FaultResult(name)
        r.check("ran", False, f"campaign error: {type(exc).__name__}: {exc}")
        r.seconds = time.monotonic() - t0
        return [r.finish()]


def run_campaign(quick: bool = False, log: Callable[[str], None] | None = print, env: dict | None = None,
                 controller_module: str = "fts_control.ros.controller_node",
                 supervisor_module: str = "fts_control.ros.supervisor_node") -> Campaign:
    """Every fault of the list: managed start, then two lockstep cells (one with persistence, one on the wall
    clock).  About 2-3 minutes on a 2-core host; ``quick``: a subset on the first cell only."""
    t0 = time.monotonic()
    env = env if env is not None else isolated_env()
    mods = {"controller_module": controller_module, "supervisor_module": supervisor_module}
    c = Campaign()
    if log:
        p = nominal_params()            # the limits of both cells (the monitor takes them from each cell's own)
        log(f"# fault campaign: ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}, localhost only; every command checked "
            f"against [{p['u_min']}, {p['u_max']}] V and {p['safety.slew_rate'] * p['sample_time']:g} V per sample")
        log(HEADER)
    c.add(_guard("managed start", lambda: fault_managed_start(env)), log)
    c.add(_guard("learned file of another configuration", lambda: fault_mismatched_learned_file(env)), log)

    # cell A: lockstep, sample-time watchdog, persistence; started on a corrupt learned-signal file
    with tempfile.TemporaryDirectory(prefix="fts_campaign_") as wd:
        path = Path(wd) / "learned.bin"
        original = corrupt_learned_file(path)
        cell = Cell(env, namespace=f"fault_a{os.getpid()}", persistence_path=str(path), workdir=wd, **mods)
        r = FaultResult("start: corrupt learned-signal file (checksum)")
        try:
            cell.start()
            warm_up(cell, 2)
            check_refused_file(r, path, original, cell.ctl.log(), "checksum")
            c.results.append(r)                   # logged when the run is over (never overwritten?)
            steps = [
                ("parameter out of range", lambda: fault_parameter_out_of_range(cell)),
                ("killed controller", lambda: fault_killed_controller(cell)),
                ("restart after a path switch", lambda: fault_restart_after_path_switch(cell)),
                ("spindle stop", lambda: fault_spindle_stop(cell)),
                ("bad encoder input", lambda: fault_bad_encoder_input(cell)),
                ("dropped samples", lambda: fault_dropped_samples(cell)),
                ("stalled supervisor", lambda: fault_stalled_supervisor(cell)),
                ("killed supervisor", lambda: fault_killed_supervisor(cell)),
                ("corrupt spindle phase", lambda: fault_corrupt_spindle(cell)),
                # the events of issue 9, each judged by the measured tracking (no silent runaway)
                ("open-loop gaps at a peak", lambda: fault_gap_at_peak(cell)),
                ("live u_max", lambda: fault_live_change(cell, "u_max", 0.0, cell.params["u_max"])),
                ("live smc.k_n", lambda: fault_live_change(cell, "smc.k_n", 1e5, cell.params["smc.k_n"])),
                ("deactivate / activate", lambda: fault_deactivate_activate(cell)),
                ("reset while the spindle stands", lambda: fault_reset_while_spindle_stopped(cell)),
            ]
            if quick:
                steps = [st for st in steps if st[0] in ("killed controller", "restart after a path switch",
                                                         "spindle stop", "bad encoder input")]
            for name, fn in steps:
                if not cell.ctl.alive():          # a crash is its fault's result; the next fault needs a controller
                    cell.restart_controller()
                c.add(_guard(name, fn), log)
            q = quarantined(path)
            r.check("the refused file was never overwritten during the run", len(q) == 1
                    and q[0].read_bytes() == original)
        except Exception as exc:
            r.check("cell ran", False, f"{type(exc).__name__}: {exc}")
            if r not in c.results:
                c.results.append(r)
        finally:
            c.add_runaways("A", cell)
            cell.close()
        r.finish()
        if log:
            log(format_row(r))
    if quick:
        c.seconds = time.monotonic() - t0
        return c

    # cell B: lockstep, wall-clock watchdog (the encoder stream stops)
    # (a 300 ms watchdog: on this shared 2-core host a lockstep round trip, or the wait for a lagging
    # supervisor's credit, stalls for 100 ms now and then)
    cell = Cell(env, namespace=f"fault_b{os.getpid()}", time_base="wall", resend_timeout=0.01,
                watchdog_timeout=WALL_WATCHDOG, **mods)
    try:
        cell.start()
        warm_up(cell, 2)
        c.add(_guard("samples stop", lambda: fault_samples_stop(cell)), log)
    except Exception as exc:
        rr = FaultResult("wall-clock cell")
        rr.check("ran", False, f"{type(exc).__name__}: {exc}")
        c.add([rr.finish()], log)
    finally:
        c.add_runaways("B", cell)
        cell.close()
        if log:
            for n in cell.notes:
                log(f"# note (wall-clock cell): {n}")
    c.seconds = time.monotonic() - t0
    return c
