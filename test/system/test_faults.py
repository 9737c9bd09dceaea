"""Fault injection over real DDS: each test starts a cell (simulator, controller, supervisor as processes on a
private domain), injects one kind of fault through fts_control.campaign.faults and asserts what was kept.

Every output of the controller is checked by the monitor of fts_control.campaign.faults (finite, within [u_min, u_max],
steps within safety.slew_rate * sample_time).  A check listed in faults.KNOWN_ISSUES fails with the nodes as
they are (a defect found by the campaign, with its fix in the campaign report): the test then asserts every
other check and ends as xfail naming the defect; once the defect is fixed, the test passes.
"""
from __future__ import annotations

import itertools
import os
import re

import pytest

from fts_control.campaign import faults as F
from rosutil import isolated_env

_ns = itertools.count()


def namespace(tag: str) -> str:
    tag = "_".join(t for t in re.split(r"[^A-Za-z0-9]+", tag) if t)
    return f"tf_{tag}_{os.getpid()}_{next(_ns)}"


def assert_kept(results: list[F.FaultResult]) -> list[str]:
    """No check failed, except those of a known defect (returned; :func:`done` makes the test xfail)."""
    unknown, known = [], []
    for r in results:
        assert r.injected, r.name
        assert r.out_of_range_outputs == 0, f"{r.name}: output out of range"
        assert r.slew_violations == 0, f"{r.name}: slew limit exceeded"
        for k in r.failed:
            text = f"{r.name}: {k} ({r.notes.get(k, '')})"
            if k in F.KNOWN_ISSUES:
                known.append(f"{text} -> defect: {F.KNOWN_ISSUES[k]}")
            else:
                unknown.append(text)
    assert not unknown, "\n".join(unknown)
    return known


def done(known: list[str]) -> None:
    if known:
        pytest.xfail(" | ".join(known))


def by_name(results: list[F.FaultResult], word: str) -> F.FaultResult:
    return next(r for r in results if word in r.name)


@pytest.fixture
def cell(request):
    """A lockstep cell (sample-time watchdog of 50 ms), warmed up: 1 iteration measured."""
    c = F.Cell(isolated_env(), namespace=namespace(request.node.name[5:20]))
    c.start()
    try:
        F.warm_up(c, 1)
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def persistent_cell(tmp_path_factory):
    """One lockstep cell with persistence, started on a corrupt learned-signal file; shared by the tests
    whose fault leaves the cell healthy (each test re-checks that)."""
    wd = tmp_path_factory.mktemp("persistent_cell")
    path = wd / "learned.bin"
    original = F.corrupt_learned_file(path)
    c = F.Cell(isolated_env(), namespace=namespace("persist"), persistence_path=str(path), workdir=str(wd))
    c.start()
    c.corrupt_original = original
    try:
        F.warm_up(c, 2)
        yield c
    finally:
        c.close()


def healthy(c: F.Cell) -> F.Cell:
    if not c.ctl.alive():
        c.restart_controller()
    d = c.h.diag()
    if d is not None and d.get("state") == "FAULT":
        c.h.trigger("controller/reset_fault")
    return c


# -- managed start ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", range(3), ids=["out_of_range_parameter", "malformed_yaml", "bad_toolpath_csv"])
def test_managed_start_refuses_bad_configuration(case):
    r = F.fault_managed_start(isolated_env(), only=case)[0]
    assert r.kept["exit_code"] != 0, r.kept            # never runs half-configured
    known = assert_kept([r])
    if not known:
        assert r.kept["exit_code"] == 2 and "controller:" in r.kept["message"], r.kept
    done(known)


def test_learned_file_of_another_configuration_is_refused_and_kept():
    r = F.fault_mismatched_learned_file(isolated_env())[0]
    done(assert_kept([r]))
    assert r.kept["kept_as"] and "another configuration" in r.kept["message"], r.kept


def test_corrupt_learned_file_at_start_is_refused_kept_never_overwritten(persistent_cell):
    c = persistent_cell
    r = F.FaultResult("start: corrupt learned-signal file")
    F.check_refused_file(r, c.persistence_path, c.corrupt_original, c.ctl.log(all_generations=True), "checksum")
    q = F.quarantined(c.persistence_path)
    assert len(q) == 1 and q[0].read_bytes() == c.corrupt_original     # byte-identical, aside
    done(assert_kept([r.finish()]))


# -- while running ---------------------------------------------------------------------------------------------
def test_parameter_out_of_range_while_running_is_refused(persistent_cell):
    r = F.fault_parameter_out_of_range(healthy(persistent_cell))[0]
    assert "smc.k_n" in r.kept["reason"] and r.kept["value_after"] == 1500.0, r.kept
    done(assert_kept([r]))


def test_spindle_stop_latches_ramps_freezes_and_resets(persistent_cell):
    r = F.fault_spindle_stop(healthy(persistent_cell))[0]
    known = assert_kept([r])
    assert "spindle stopped" in r.kept.get("fault_reason", ""), r.kept
    assert r.kept["learned_while_faulted"] == r.kept["learned_before"]          # learning frozen
    assert r.checks.get("saved learning unchanged while faulted"), r.notes     # the file too
    if not known:
        assert r.kept["learned_after_reset"] > r.kept["learned_before"]        # resumed after the reset
    done(known)


def test_killed_controller_resumes_from_last_saved_iteration(persistent_cell):
    r = F.fault_killed_controller(healthy(persistent_cell))[0]
    known = assert_kept([r])
    assert r.kept.get("file_corrupt", 0) == 0                                    # loadable at every check
    if not known:
        assert r.iterations_lost == 0, r.kept
        assert r.kept["loaded_at_restart"] == r.kept["saved_iterations_at_kill"] > 0
        assert r.kept["file_checks"] > 10
    done(known)


def test_dropped_samples_and_stopped_stream():
    """Wall-clock watchdog (100 ms): samples lost while the DAC holds (stamp gap), and the stream stopping."""
    c = F.Cell(isolated_env(), namespace=namespace("drops"), time_base="wall", resend_timeout=0.01,
               watchdog_timeout=0.1)
    c.start()
    try:
        F.warm_up(c, 1)
        results = F.fault_dropped_samples(c, short=100, long=2000) + F.fault_samples_stop(c)
    finally:
        c.close()
    known = assert_kept(results)
    long = by_name(results, "dropped samples, long")
    assert "missing" in long.kept.get("fault_reason", "") or "stale" in long.kept.get("fault_reason", ""), long.kept
    assert long.kept["learned_while_faulted"] == long.kept["learned_before"]     # learning frozen
    stop = by_name(results, "samples stop, long")
    assert stop.kept["outputs_while_stopped"] > 0, stop.kept                     # ramped without samples
    done(known)


def test_bad_inputs_are_rejected_counted_and_not_learned(cell):
    results = F.fault_bad_encoder_input(cell) + F.fault_corrupt_spindle(cell)
    known = assert_kept(results)
    enc = results[0]
    assert enc.bad_inputs >= 1000 and sum(r.bad_inputs for r in results) >= 1000
    assert enc.checks["every bad input rejected and counted on /diagnostics"], enc.notes
    assert enc.kept["eta_hat_max"] <= F.ETA_MAX
    done(known)


def test_stalled_and_killed_supervisor(cell):
    results = F.fault_stalled_supervisor(cell) + F.fault_killed_supervisor(cell)
    known = assert_kept(results)
    stall, kill = results
    assert stall.checks["controller kept controlling during the stall"], stall.notes
    assert kill.checks["controller kept controlling without the supervisor"], kill.notes
    assert kill.checks["metrics continue after the restart"], kill.notes
    assert cell["supervisor"].alive()
    done(known)
