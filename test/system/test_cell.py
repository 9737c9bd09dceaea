"""The whole cell over real DDS: per-iteration numbers equal the offline experiment's.

Three nodes as separate processes on an isolated domain, and again composed in one
process; the test process listens to the ``metrics`` topic as any tool would.  Every wait
is for an event (an iteration's metrics, the process ending) under a generous overall
timeout, never a fixed window of wall time: a busy machine only makes them slower.
"""
import math
import re

import pytest
from rosutil import Probe, isolated_env, metrics_reader, start, stop

from fts_control.bench.lockstep_load import offline_as_cell
from fts_control.core import params as P
from fts_control.tools.experiment import run

ITER = 3
TIMEOUT = 600.0          # overall bound of a run: only a failure waits this long
#: the simulated encoder's own error, nm rms: 1 nm white noise and the 1.2 nm quantum's q/sqrt(12)
ENCODER_RMS_NM = math.hypot(1.0, 1.2 / math.sqrt(12.0))


def offline(law: str, scenario: str = "nominal"):
    return list(run(P.load(scenario, overrides={"law": law}), ITER))


def offline_with_phase_messages(law: str, **overrides):
    """The offline experiment with the nodes' 200 Hz spindle phase emulated (exact to rounding at constant speed)."""
    return offline_as_cell(P.load("nominal", overrides={"law": law, **overrides}), ITER)


def run_cell(env, extra, namespace="axis_z", timeout=TIMEOUT):
    probe = Probe(env)
    got = probe.metrics(namespace)
    cell = start("fts_control.ros.cell", metrics_reader(["--iterations", str(ITER), "--namespace", namespace]
                                                        + extra), env)
    try:
        # the event: the last iteration's metrics, or the cell ending (then the latched metrics still come)
        probe.spin_until(lambda: len(got) >= ITER or cell.poll() is not None, timeout)
        probe.spin_until(lambda: len(got) >= ITER, 60.0)
        out, _ = cell.communicate(timeout=timeout)
    finally:
        stop(cell)
        probe.close()
    return got, out


def check_equal(got, ref, out):
    assert len(got) >= ITER, out
    for m in ref:
        g = got[m.iteration]
        assert g["samples"] == 5000
        # the simulator's ground truth through DDS: the same samples, the same numbers
        assert g["e_rms_true_nm"] == pytest.approx(m.e_rms_nm, rel=1e-9), out
        assert g["e_max_true_nm"] == pytest.approx(m.e_max_nm, rel=1e-9), out
        # the encoder adds its 1 nm noise and 1.2 nm steps (independent of the error: they add in quadrature,
        # which matters at the few nm ILC-ASMC reaches by iteration 3 since issue 13)
        assert g["e_rms_nm"] == pytest.approx(math.hypot(m.e_rms_nm, ENCODER_RMS_NM), rel=0.01)
    assert "   ! " not in out, out               # nothing lost, late or unlearned


@pytest.mark.parametrize("law", ["ilc_asmc", "pid"])
def test_separate_processes_equal_offline(law):
    got, out = run_cell(isolated_env(), ["--separate", "--controller", law])
    check_equal(got, offline(law), out)


def test_composed_equals_offline():
    got, out = run_cell(isolated_env(), ["--controller", "ilc_asmc"])
    check_equal(got, offline("ilc_asmc"), out)
    assert "samples/s" in out and "composed" in out


def test_composed_with_spindle_ripple_equals_offline_with_the_phase_messages():
    """+-5 % ripple: each node takes theta from the phase message that covers the sample (never an older one);
    the separate cell with ripple, under load: test_lockstep_load.py."""
    got, out = run_cell(isolated_env(), ["--ros-args", "-p", "spindle.ripple:=0.05"], namespace="axis_r")
    ref = offline_with_phase_messages("ilc_asmc", **{"spindle.ripple": 0.05})
    assert len(got) >= ITER, out
    for m in ref:
        g = got[m.iteration]
        assert g["samples"] == m.samples, (g["samples"], m.samples)      # the same boundaries, to the sample
        assert g["e_rms_true_nm"] == pytest.approx(m.e_rms_nm, rel=1e-9), out
        assert g["e_max_true_nm"] == pytest.approx(m.e_max_nm, rel=1e-9), out
    assert "   ! " not in out, out


def test_two_namespaced_cells_in_one_domain_do_not_cross():
    env = isolated_env()
    a = start("fts_control.ros.cell", ["--iterations", "2", "--namespace", "axis_a", "--controller", "pid"], env)
    b = start("fts_control.ros.cell", ["--iterations", "2", "--namespace", "axis_b", "--controller", "ilc_asmc"], env)
    try:
        out_a, _ = a.communicate(timeout=TIMEOUT)
        out_b, _ = b.communicate(timeout=TIMEOUT)
    finally:
        stop(a, b)
    ref_a, ref_b = offline("pid")[:2], offline("ilc_asmc")[:2]

    def rows(out):
        return [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    ra, rb = rows(out_a), rows(out_b)
    assert len(ra) == 2 and len(rb) == 2, (out_a, out_b)
    for r, m in zip(ra, ref_a):
        assert float(r[-1]) == pytest.approx(m.e_rms_nm, abs=0.006)
    for r, m in zip(rb, ref_b):
        assert float(r[-1]) == pytest.approx(m.e_rms_nm, abs=0.006)
    assert not math.isclose(float(ra[1][-1]), float(rb[1][-1]))


def test_tool_path_switched_at_a_boundary_and_back():
    """A CNC hands a new tool path over mid-run; controller and supervisor switch at the same index."""
    from std_msgs.msg import String

    from fts_control.ros import qos
    env = isolated_env()
    probe = Probe(env)
    got = probe.metrics("axis_t")
    pub = probe.node.create_publisher(String, "/axis_t/tool_path", qos.QOS_LATCHED)
    cell = start("fts_control.ros.cell", metrics_reader(["--iterations", "10", "--namespace", "axis_t"]), env)
    try:
        assert probe.spin_until(lambda: 3 in got, TIMEOUT), cell.stdout
        pub.publish(String(data="kind: harmonics\nharmonic_orders: [10.0, 30.0]\n"
                                "harmonic_amplitudes: [1.0e-5, 5.0e-6]\nharmonic_phases: [0.0, 0.0]"))
        assert probe.spin_until(lambda: 6 in got, TIMEOUT)
        pub.publish(String(data="kind: sine"))
        assert probe.spin_until(lambda: 10 in got, TIMEOUT)
        out, _ = cell.communicate(timeout=TIMEOUT)
    finally:
        stop(cell)
        probe.close()
    rms = [got[i]["e_rms_true_nm"] for i in range(1, 11)]
    # requested during iteration 4, announced at its end, switched in at the start of iteration 6
    assert rms[5] > 3 * rms[4], rms             # the new path starts from no learning...
    assert rms[5] < 1000, rms                   # ...but the supervisor measures against the same path
    assert rms[7] < 0.7 * rms[5], rms           # and it learns
    # back to the sine (requested in 7, switched in at 9): it resumes from what was learned for it
    assert rms[8] < 0.5 * rms[0], rms


def test_parameters_and_services_answer_during_a_run():
    """ros2 param set and the services while the cell runs at full speed (composed, one thread)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import SetBool
    env = isolated_env()
    probe = Probe(env)
    got = probe.metrics("axis_p")
    cell = start("fts_control.ros.cell", metrics_reader(["--iterations", "8", "--namespace", "axis_p"]), env)
    try:
        assert probe.spin_until(lambda: 2 in got, TIMEOUT)
        req = SetParameters.Request(parameters=[Parameter(name="smc.k_n", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=1400.0))])
        ok = probe.call(SetParameters, "/axis_p/controller/set_parameters", req, timeout=60).results[0]
        req.parameters[0].value.double_value = -1.0
        bad = probe.call(SetParameters, "/axis_p/controller/set_parameters", req, timeout=60).results[0]
        frz = probe.call(SetBool, "/axis_p/controller/set_learning", SetBool.Request(data=False), timeout=60)
        assert ok.successful and not bad.successful and "smc.k_n" in bad.reason
        assert frz.success                          # answered by the running cell itself (it serves them)
        assert probe.spin_until(lambda: 8 in got, TIMEOUT)
        cell.communicate(timeout=TIMEOUT)
    finally:
        stop(cell)
        probe.close()
    rms = [got[i]["e_rms_true_nm"] for i in range(1, 9)]
    assert rms[-1] < 100.0, rms                     # frozen learning keeps playing the learned signal


def test_composed_on_a_rig_with_more_delay_catches_its_oscillation_as_offline():
    """Two samples of computation delay, the defaults not commissioned (issue 13): the controller's oscillation
    guard finds the delay (core/delay_check.py) at the same sample as offline and predicts across it, the numbers
    equal the offline run's, and it says so."""
    over = {"plant.delay_samples": 2}
    got, out = run_cell(isolated_env(), ["--ros-args", "-p", "plant.delay_samples:=2"], namespace="axis_d")
    ref = list(run(P.load("nominal", overrides={"law": "ilc_asmc", **over}), ITER))
    assert len(got) >= ITER, out
    for m in ref:
        g = got[m.iteration]
        assert g["e_rms_true_nm"] == pytest.approx(m.e_rms_nm, rel=1e-9), out
        assert g["e_max_true_nm"] == pytest.approx(m.e_max_nm, rel=1e-9), out
    assert re.search(r"the loop oscillated at 6\d\d Hz .*: delay compensation 1 -> 2 samples", out), out
    # the boundary it did not learn at is said, with its reason (no silent loss, issue 11)
    assert re.search(r"boundaries did not learn \(last: boundary 1 .*: the loop oscillated in the iteration", out), out
