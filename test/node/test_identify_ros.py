"""Identification through the drive's topics (``identify --ros``) against the simulator node.

Lockstep: the simulator's plant is the offline plant and every sample is answered in order, so the
measurement and the fit are the offline ones to the last bit.  Free-running: commands come late and the
drive holds the previous one, but it reports the voltage it applied (the encoder's effort), and the fit is the
offline one within 0.5 %.  Refusals: an active controller on the command topic, an amplitude above the limit.
"""
import json
import os
import subprocess
import sys
import time

import pytest
import yaml
from rosutil import ROOT, isolated_env, scenario, start, stop

from fts_control.tools import identify as ident

#: a short sweep around the 247 Hz resonance (the full 41-point one is ~300 000 samples)
SWEEP = ["--points", "10", "--f-min", "20", "--settle", "0.05", "--max-measure", "0.05", "--no-resonances"]
CFG = ident.SweepConfig(f_min_hz=20.0, points=10, settle_s=0.05, max_measure_s=0.05)
TIMEOUT = 600.0


def _env():
    d = os.environ.get("FTS_TEST_DOMAIN")
    return isolated_env(int(d) if d else None)


def _drive(env, namespace, *extra):
    """The simulator node alone, as a drive for identification (the disturbances identify --offline turns off)."""
    args = ["--ros-args", "--params-file", scenario("nominal"), "-r", f"__ns:=/{namespace}",
            "-p", "expect_subscribers:=1"]
    for k, v in ident.IDENTIFICATION_OVERRIDES.items():
        args += ["-p", f"{k}:={str(v).lower()}"]
    return start("fts_control.ros.simulator_node", args + list(extra), env)


def _identify(env, *args, timeout=TIMEOUT):
    return subprocess.run([sys.executable, "-m", "fts_control.identify", "--ros", *args], env=env, cwd=str(ROOT),
                          capture_output=True, text=True, timeout=timeout)


def test_lockstep_identification_through_the_topics_equals_offline(tmp_path):
    env = _env()
    sim = _drive(env, "idz")
    model = tmp_path / "model.yaml"
    try:
        res = _identify(env, "--namespace", "idz", *SWEEP, "--output", str(model))
    finally:
        stop(sim)
    assert res.returncode == 0, res.stdout + res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    meas, fit = ident.identify_offline(ident.identification_params("nominal"), CFG)
    assert got["samples"] == meas.total_samples
    assert got["mode"] == "lockstep"
    for k in ("a1", "a2", "b", "residual", "delay_s"):
        assert got[k] == pytest.approx(getattr(fit, k), rel=1e-12), k
    params = yaml.safe_load(model.read_text())["/**"]["ros__parameters"]["model"]
    assert params == pytest.approx({"a1": fit.a1, "a2": fit.a2, "b": fit.b}, rel=1e-12)
    assert "ROS drive /idz/simulator" in model.read_text()


def _wait_for_state(probe, fqn, label, timeout=120.0):
    """The event the refusal needs: the node is in the lifecycle state (its process may start slowly)."""
    from lifecycle_msgs.srv import GetState
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            st = probe.call(GetState, f"{fqn}/get_state", GetState.Request(), timeout=min(30.0, timeout))
        except Exception:                   # (not there yet)
            st = None
        if st is not None and st.current_state.label == label:
            return
        probe.spin_until(lambda: False, 0.2)
    raise AssertionError(f"{fqn} not {label} within {timeout} s")


def test_refused_while_an_active_controller_commands_the_drive():
    from rosutil import Probe
    env = _env()
    cell = start("fts_control.ros.cell", ["--iterations", "1000", "--namespace", "ida", "--controller", "pid"], env)
    probe = Probe(env)
    try:
        _wait_for_state(probe, "/ida/controller", "active")          # the cell is up before identify looks
        res = _identify(env, "--namespace", "ida", *SWEEP, "--timeout", "60")
    finally:
        probe.close()
        stop(cell)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "/ida/controller is active" in res.stderr and "ros2 lifecycle set /ida/controller deactivate" in res.stderr
    assert "cleanup" in res.stderr


def test_refused_while_an_inactive_controller_answers_the_drive():
    """Configured, not active: it still answers every sample with the safe voltage, so it is refused too."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rosutil import Probe
    env = _env()
    sim = _drive(env, "idi")
    ctl = start("fts_control.ros.controller_node", ["--ros-args", "--params-file", scenario("nominal"),
                                                    "-r", "__ns:=/idi", "-p", "autostart:=false"], env)
    probe = Probe(env)
    try:
        req = ChangeState.Request()
        req.transition.id = Transition.TRANSITION_CONFIGURE
        assert probe.call(ChangeState, "/idi/controller/change_state", req, timeout=120.0).success
        state = probe.call(GetState, "/idi/controller/get_state", GetState.Request(), timeout=60.0)
        assert state.current_state.label == "inactive"
        res = _identify(env, "--namespace", "idi", *SWEEP, "--timeout", "60")
    finally:
        probe.close()
        stop(ctl, sim)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "/idi/controller is inactive" in res.stderr and "cleanup" in res.stderr, res.stderr


def test_refused_above_the_amplitude_limit():
    res = _identify(isolated_env(), "--amplitude", "2.0", timeout=60)
    assert res.returncode == 2 and "exceeds --max-amplitude 1 V" in res.stderr, res.stderr


#: free-running at a tenth of real time (1 000 samples/s of wall clock): on a loaded 2-core host many commands
#: still come late (the drive holds the previous one); the applied voltage it reports accounts for them
FREE_RUNNING_RATE = "0.1"


def test_free_running_identification_with_the_applied_voltage_equals_offline(tmp_path):
    env = _env()
    sim = _drive(env, "idf", "-p", "mode:=free_running", "-p", f"rate_factor:={FREE_RUNNING_RATE}")
    model = tmp_path / "model.yaml"
    try:
        res = _identify(env, "--namespace", "idf", *SWEEP, "--output", str(model))
    finally:
        stop(sim)
    assert res.returncode == 0, res.stdout + res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["mode"] == "free_running" and got["applied_reported"] is True
    assert "applied voltage reported for every sample" in res.stdout
    _, fit = ident.identify_offline(ident.identification_params("nominal"), CFG)
    for k in ("a1", "a2", "b"):
        assert got[k] == pytest.approx(getattr(fit, k), rel=5e-3), (k, got)
    assert "ROS drive /idf/simulator (free_running)" in model.read_text()
