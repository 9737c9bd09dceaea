"""Fault injection over real DDS: each test starts a cell (simulator, controller, supervisor as processes on a
private domain), injects one kind of fault through fts_control.campaign and asserts what was kept.

Every output of the controller is checked by the campaign's monitor (finite, within [u_min, u_max], steps
within safety.slew_rate * sample_time, the limits of the parameters the cell runs with); any check of a
fault that fails fails its test.  Waits are for events (a status, a count of samples, an iteration's
metrics) under generous timeouts, never for a wall-clock window.
"""
from __future__ import annotations

import itertools
import math
import os
import re

import pytest

from fts_control.campaign import cases_inputs as inputs
from fts_control.campaign import cases_lifecycle as lifecycle
from fts_control.campaign.checks import NOT_SILENT, FaultResult, warm_up
from fts_control.campaign.harness import Harness
from fts_control.campaign.monitor import classify_command, silent_runaways
from fts_control.campaign.processes import WALL_WATCHDOG, Cell, isolated_env
from fts_control.campaign.relay import COMMAND, ENCODER, HOLD, HOLD_NAME
from fts_control.core import params as P
from fts_control.ros.wire import decode_data, encode

_ns = itertools.count()


@pytest.fixture(scope="module", autouse=True)
def discovery_on_this_host():
    """The campaign's node in this process discovers on this host only (rcl reads that from the environment)."""
    env = isolated_env()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
        mp.delenv("ROS_STATIC_PEERS", raising=False)
        yield


def namespace(tag: str) -> str:
    tag = "_".join(t for t in re.split(r"[^A-Za-z0-9]+", tag) if t)
    return f"tf_{tag}_{os.getpid()}_{next(_ns)}"


def assert_kept(results: list[FaultResult]) -> None:
    """Every fault injected, no output out of range or too steep, no check failed."""
    failed = []
    for r in results:
        assert r.injected, r.name
        assert r.out_of_range_outputs == 0, f"{r.name}: output out of range"
        assert r.slew_violations == 0, f"{r.name}: slew limit exceeded"
        failed += [f"{r.name}: {k} ({r.notes.get(k, '')})" for k in r.failed]
    assert not failed, "\n".join(failed)


def by_name(results: list[FaultResult], word: str) -> FaultResult:
    return next(r for r in results if word in r.name)


@pytest.fixture
def cell(request):
    """A lockstep cell (sample-time watchdog of 50 ms), warmed up: 1 iteration measured."""
    c = Cell(isolated_env(), namespace=namespace(request.node.name[5:20]))
    c.start()
    try:
        warm_up(c, 1)
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def persistent_cell(tmp_path_factory, discovery_on_this_host):
    """One lockstep cell with persistence, started on a corrupt learned-signal file; shared by the tests
    whose fault leaves the cell healthy (each test re-checks that)."""
    wd = tmp_path_factory.mktemp("persistent_cell")
    path = wd / "learned.bin"
    original = lifecycle.corrupt_learned_file(path)
    c = Cell(isolated_env(), namespace=namespace("persist"), persistence_path=str(path), workdir=str(wd))
    c.start()
    c.corrupt_original = original
    try:
        warm_up(c, 2)
        yield c
    finally:
        c.close()


def healthy(c: Cell) -> Cell:
    if not c.ctl.alive():
        c.restart_controller()
    d = c.h.diag()
    if d is not None and d.get("state") == "FAULT":
        c.h.trigger("controller/reset_fault")
    return c


# -- the relay's holds are never the controller's commands ------------------------------------------------
def test_hold_is_told_from_a_controller_command_whatever_its_size():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    cmd = COMMAND.wire.pack(123_400_000, (1e-6, 2.5))
    assert classify_command(cmd) == ("controller", 123_400_000, 1e-6, 2.5)
    hold = HOLD.wire.pack(123_500_000, (1e-6, 2.5))
    assert classify_command(hold)[0] == "hold"
    msg = JointState(name=[HOLD_NAME], position=[1e-6], effort=[2.5])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 123_600_000
    raw = serialize_message(msg)
    for cut in (0, 8):               # as rclpy serializes it (92 bytes) and without the trailing padding
        assert classify_command(raw[:len(raw) - cut])[0] == "hold", len(raw) - cut


def test_relay_patches_a_value_and_keeps_the_rest_in_both_layouts():
    # the nodes' layout (y, true y, and the applied voltage as effort) and a rig's without effort
    fast = ENCODER.wire.pack(5_000_000, (1e-6, 2e-6, 0.5, 0.5))
    foreign = encode(5_000_000, ("fts_z", "fts_z_true"), (1e-6, 2e-6), frame_id="rig")    # not the nodes' bytes
    for raw in (fast, foreign):
        out = decode_data(ENCODER.replace(raw, 0, math.inf))
        assert (out.stamp_ns, out.position) == (5_000_000, (math.inf, 2e-6)), out
    assert decode_data(ENCODER.replace(fast, 0, 0.0)).effort == (0.5, 0.5)      # the rest kept
    assert decode_data(ENCODER.replace(foreign, 0, 0.0)).frame_id == "rig"


def test_holds_over_dds_are_never_checked_as_controller_commands():
    """Holds (raw and as messages DDS serializes) and controller commands on one topic: only the latter count."""
    from sensor_msgs.msg import JointState
    p = P.load("nominal")
    h = Harness(isolated_env(), p, namespace=namespace("holds"))
    try:
        assert h.run_until(lambda: h.relay.pub_cmd.get_subscription_count() >= 1, 20.0)    # the monitor's
        n = 50
        for k in range(n):
            h.relay.pub_cmd.publish(COMMAND.wire.pack(k * 100_000, (0.0, 0.01 * k)))
            h.relay.pub_cmd.publish(HOLD.wire.pack(k * 100_000, (0.0, 9.0)))
            msg = JointState(name=[HOLD_NAME], position=[0.0], effort=[-9.0])
            msg.header.stamp.nanosec = k * 100_000
            h.relay.pub_cmd.publish(msg)
        assert h.run_until(lambda: len(h.mon.u) >= n and h.mon.holds_seen >= 2 * n, 30.0), \
            (len(h.mon.u), h.mon.holds_seen)
        assert len(h.mon.u) == n and h.mon.holds_seen == 2 * n
        assert h.mon.slew_violations == 0 and h.mon.out_of_range == 0
        assert h.relay.last_command == (0.0, 0.01 * (n - 1))      # taken from the controller's commands only
    finally:
        h.close()


# -- managed start ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", range(3), ids=["out_of_range_parameter", "malformed_yaml", "bad_toolpath_csv"])
def test_managed_start_refuses_bad_configuration(case):
    r = lifecycle.fault_managed_start(isolated_env(), only=case)[0]
    assert r.kept["exit_code"] != 0, r.kept            # never runs half-configured
    assert_kept([r])
    assert r.kept["exit_code"] == 2 and "controller:" in r.kept["message"], r.kept


def test_learned_file_of_another_configuration_is_refused_and_kept():
    r = lifecycle.fault_mismatched_learned_file(isolated_env())[0]
    assert_kept([r])
    assert r.kept["kept_as"] and "another configuration" in r.kept["message"], r.kept


def test_corrupt_learned_file_at_start_is_refused_kept_never_overwritten(persistent_cell):
    c = persistent_cell
    r = FaultResult("start: corrupt learned-signal file")
    lifecycle.check_refused_file(r, c.persistence_path, c.corrupt_original, c.ctl.log(all_generations=True),
                                 "checksum")
    q = lifecycle.quarantined(c.persistence_path)
    assert len(q) == 1 and q[0].read_bytes() == c.corrupt_original     # byte-identical, aside
    assert_kept([r.finish()])


# -- while running ---------------------------------------------------------------------------------------------
def test_parameter_out_of_range_while_running_is_refused(persistent_cell):
    r = inputs.fault_parameter_out_of_range(healthy(persistent_cell))[0]
    assert "smc.k_n" in r.kept["reason"] and r.kept["value_after"] == persistent_cell.params["smc.k_n"], r.kept
    assert_kept([r])


def test_spindle_stop_latches_ramps_freezes_and_resets(persistent_cell):
    r = inputs.fault_spindle_stop(healthy(persistent_cell))[0]
    assert_kept([r])
    assert "spindle stopped" in r.kept.get("fault_reason", ""), r.kept
    assert r.kept["learned_while_faulted"] == r.kept["learned_before"]          # learning frozen
    assert r.checks.get("saved learning unchanged while faulted"), r.notes     # the file too
    assert r.kept["learned_after_reset"] > r.kept["learned_before"]            # resumed after the reset


def test_killed_controller_resumes_from_last_saved_iteration(persistent_cell):
    r = lifecycle.fault_killed_controller(healthy(persistent_cell))[0]
    assert_kept([r])
    assert r.kept.get("file_corrupt", 0) == 0                                    # loadable at every check
    assert r.iterations_lost == 0, r.kept
    assert r.kept["loaded_at_restart"] == r.kept["saved_iterations_at_kill"] > 0
    assert r.kept["file_checks"] > 10


def test_dropped_samples(cell):
    """Samples lost while the DAC holds: a stamp gap, judged in the stamp time base (no wall clock involved,
    so no host stall can decide it): short (100 < 500 samples) survived, long (1000) latched."""
    results = inputs.fault_dropped_samples(cell, short=100, long=1000)
    assert_kept(results)
    long = by_name(results, "dropped samples, long")
    assert "missing" in long.kept.get("fault_reason", ""), long.kept
    assert long.kept["learned_while_faulted"] == long.kept["learned_before"]     # learning frozen
    for r in results:                                                            # every hold told apart
        assert r.kept["holds_recognised"] == r.kept["holds_sent"] > 0, r.kept


def test_stopped_stream_on_the_wall_clock():
    """Wall-clock watchdog (300 ms): the stream stopping, short (survived) and long (latched, ramped).

    A busy host stalls the lockstep cell now and then for longer than the watchdog; such a stall is a
    correct "stale" alarm, told apart from the injected pause by the monitor's measure of how long the
    controller really went without a sample (a fault that no stall explains still fails)."""
    c = Cell(isolated_env(), namespace=namespace("stops"), time_base="wall", resend_timeout=0.01,
             watchdog_timeout=WALL_WATCHDOG)
    c.start()
    try:
        warm_up(c, 1)
        results = inputs.fault_samples_stop(c)
    finally:
        c.close()
    assert_kept(results)
    short = by_name(results, "samples stop, short")
    assert short.kept["state"] == "OK" or len(short.kept["host_stall_alarms"]) == 3, short.kept
    stop = by_name(results, "samples stop, long")
    assert "stale" in stop.kept.get("fault_reason", ""), stop.kept
    assert stop.kept["outputs_while_stopped"] > 0, stop.kept                     # ramped without samples
    assert stop.kept["learned_while_faulted"] == stop.kept["learned_before"]     # learning frozen


def test_bad_inputs_are_rejected_counted_and_not_learned(cell):
    results = inputs.fault_bad_encoder_input(cell) + inputs.fault_corrupt_spindle(cell)
    assert_kept(results)
    enc = results[0]
    assert enc.bad_inputs >= 1000 and sum(r.bad_inputs for r in results) >= 1000
    assert enc.checks["every bad input rejected and counted on /diagnostics"], enc.notes
    assert enc.kept["eta_hat_max"] <= cell.params["asmc.eta_max"]


def test_stalled_and_killed_supervisor(cell):
    results = lifecycle.fault_stalled_supervisor(cell) + lifecycle.fault_killed_supervisor(cell)
    assert_kept(results)
    stall, kill = results
    assert stall.checks["cell held within the credit window while the supervisor was stopped"], stall.notes
    assert stall.checks["no sample lost by the supervisor"], stall.notes
    assert kill.checks["controller kept controlling without the supervisor"], kill.notes
    assert kill.checks["metrics continue after the restart"], kill.notes
    assert cell["supervisor"].alive()


def test_silent_runaways_count_iterations_over_the_limit_while_the_status_was_ok():
    ok, warn, error = {"_level": 0}, {"_level": 1}, {"_level": 2}
    diags = [(0.5, ok), (1.5, ok), (2.2, ok), (2.5, error), (3.5, ok), (4.5, ok), (5.5, ok)]
    metrics = [(1.0, {"iteration": 1, "e_rms_nm": 2000.0, "e_rms_true_nm": 1900.0}),  # no status before: not judged
               (2.0, {"iteration": 2, "e_rms_nm": 10.0, "e_rms_true_nm": 1500.0}),    # true e_rms ran away, OK
               (3.0, {"iteration": 3, "e_rms_nm": 5000.0, "e_rms_true_nm": 5000.0}),  # ERROR during it (2.5)
               (4.0, {"iteration": 4, "e_rms_nm": 5000.0, "e_rms_true_nm": math.nan}),  # ERROR at its start
               (5.0, {"iteration": 5, "e_rms_nm": 1200.0, "e_rms_true_nm": math.nan}),  # ran away, OK
               (5.2, {"iteration": 6, "e_rms_nm": 3.0, "e_rms_true_nm": 3.0}),
               (6.0, {"iteration": 7, "e_rms_nm": 9000.0, "e_rms_true_nm": 9000.0})]  # no status after: not judged
    found = silent_runaways(metrics, diags, limit_nm=1000.0)
    assert [x["iteration"] for x in found] == [2, 5], found
    # a WARN (bad inputs rejected, a late phase message) is no alarm of being off track: still silent
    warned = [(t, warn if d is ok and t in (0.5, 1.5) else d) for t, d in diags]
    assert [x["iteration"] for x in silent_runaways(metrics, warned, 1000.0)] == [2, 5]
    # a status that says the output is off (inactive, at the safe voltage) claims no tracking: not silent
    off = [(t, {**d, "output_on": "False"} if t == 4.5 else d) for t, d in diags]
    assert [x["iteration"] for x in silent_runaways(metrics, off, 1000.0)] == [2]
    # an iteration whose stamps hold a loop the relay opened itself (samples dropped, held output) is the
    # injection's error, not a runaway: iteration 5 spans stamps (4e9, 5e9]
    stamped = [(t, {**m, "_stamp_ns": int(m["iteration"]) * 1_000_000_000}) for t, m in metrics]
    assert [x["iteration"] for x in silent_runaways(stamped, diags, 1000.0, [[4_500_000_000, 4_501_000_000]])] == [2]
    assert [x["iteration"] for x in silent_runaways(stamped, diags, 1000.0, [[5_000_000_001, 5_100_000_000]])] \
        == [2, 5]
    # an iteration during which the campaign had the controller killed ([kill, back] in arrival time) is not
    # judged: the dead controller said nothing, its last OK is stale; the iterations beside it still are
    assert [x["iteration"] for x in silent_runaways(metrics, diags, 1000.0, dead=[(4.2, 4.6)])] == [2]
    assert [x["iteration"] for x in silent_runaways(metrics, diags, 1000.0, dead=[(3.0, 3.9)])] == [2, 5]
    assert [x["iteration"] for x in silent_runaways(metrics, diags, 1000.0, dead=[(1.9, 2.1)])] == [5]


def test_silent_runaways_are_measured_on_a_running_cell(cell):
    """On a healthy cell no judged iteration had an ERROR status: with a limit below any error, all count."""
    h = cell.h
    assert h.run_until(lambda: len(h.mon.silent_runaways(limit_nm=-1.0)) >= 1, h.revs(4))
    assert all(math.isfinite(x["e_rms_nm"]) for x in h.mon.silent_runaways(limit_nm=-1.0))
    assert h.mon.silent_runaways() == []              # nothing near 1 um once warmed up


# -- the events of issue 9, judged by the measured tracking ---------------------------------------------------
def test_gaps_at_a_peak_and_live_gains_never_leave_it_silently_off_track(cell):
    """Open-loop gaps of 60-120 samples from near a peak, a live u_max 0 (refused: a safety limit is not live)
    and a live smc.k_n 1e5 and back: each survived or alarmed, tracking back within 2 iterations, and no
    iteration off track while /diagnostics said no fault."""
    results = (inputs.fault_gap_at_peak(cell) + inputs.fault_live_change(cell, "u_max", 0.0, cell.params["u_max"])
               + inputs.fault_live_change(cell, "smc.k_n", 1e5, cell.params["smc.k_n"]))
    assert_kept(results)
    for r in results:
        assert r.checks[NOT_SILENT] and r.kept["silent_runaways"] == 0, r.kept
    gaps, umax, kn = results
    assert gaps.kept["holds_recognised"] == gaps.kept["holds_sent"] == 60 + 90 + 120, gaps.kept
    assert not umax.kept["accepted"] and "not live" in umax.kept["outcome"], umax.kept
    if kn.kept["faults"]:                                 # alarmed: by its own cause
        assert any(a in kn.kept["fault_reason"] for a in inputs.ALARMS), kn.kept


def test_reactivation_and_reset_while_the_spindle_stands(cell):
    """Lifecycle deactivate / activate: tracks again, no latched stale fault, every status honest; then
    reset_fault while the spindle stands is refused naming it, and accepted once it runs."""
    results = lifecycle.fault_deactivate_activate(cell) + lifecycle.fault_reset_while_spindle_stopped(cell)
    assert_kept(results)
    life, stopped = results
    assert life.kept["statuses"] > 0 and life.kept["learned_after"] > life.kept["learned_before"], life.kept
    assert "spindle" in stopped.kept["refusal"] and "refused" in stopped.kept["refusal"], stopped.kept
    assert "spindle stopped" in stopped.kept["fault_reason"], stopped.kept
