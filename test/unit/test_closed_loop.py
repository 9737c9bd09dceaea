"""Closed loop on the simulated plant (offline, the same core the nodes run)."""
import json
import subprocess
import sys

import pytest

from fts_control.core import params as P
from fts_control.core.closed_loop import ClosedLoop, FeedForward, LoopSample
from fts_control.core.controller import Controller, ControllerState
from fts_control.core.params import ParameterError
from fts_control.tools.experiment import run


def open_loop_rms(iterations=2):
    """The inverse-model feed-forward alone: what no feedback achieves."""
    p = P.load("nominal")
    return list(ClosedLoop(p, FeedForward(p)).run(iterations))[-1].true.e_rms


@pytest.mark.parametrize("law", ["pid", "smc", "asmc", "ilc_asmc"])
def test_every_controller_reduces_the_error(law):
    p = P.load("nominal", overrides={"law": law})
    ms = list(run(p, 2))
    assert ms[-1].e_rms < 0.2 * open_loop_rms()
    assert ms[-1].e_rms < 400e-9


def test_ilc_error_falls_over_the_first_iterations():
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    rms = [m.e_rms for m in run(p, 5)]
    assert rms[1] < 0.6 * rms[0]
    assert rms[4] < 0.5 * rms[1]


def test_ranking_of_the_paper_is_kept():
    res = {law: list(run(P.load("nominal", overrides={"law": law}), 3))[-1].e_rms for law in P.LAWS}
    assert res["pid"] > res["smc"] > res["asmc"] > res["ilc_asmc"]


def test_bad_parameter_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    smc:\n      lambda1: -5.0\n")
    with pytest.raises(ParameterError, match=r"smc\.lambda1.*allowed \[0\.001, 100000\]"):
        P.load("nominal", files=[str(bad)])
    bad.write_text("/**:\n  ros__parameters:\n    smc: {lambda1: [1, \n")
    with pytest.raises(ParameterError, match="malformed YAML"):
        P.load("nominal", files=[str(bad)])
    bad.write_text("/**:\n  ros__parameters:\n    smc:\n      lamda1: 5.0\n")
    with pytest.raises(ParameterError, match="unknown parameter 'smc.lamda1'"):
        P.load("nominal", files=[str(bad)])
    with pytest.raises(ParameterError, match="unknown scenario 'nope'"):
        P.load("nope")


def test_experiment_cli_json_and_error_exit(tmp_path):
    out = subprocess.run([sys.executable, "-m", "fts_control.tools.experiment", "--scenario", "nominal",
                          "--controller", "asmc", "--iterations", "2", "--json"],
                         capture_output=True, text=True, check=True)
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    assert {"iteration", "e_max_nm", "e_rms_nm"} <= set(rows[0])
    bad = subprocess.run([sys.executable, "-m", "fts_control.tools.experiment", "--set", "ilc.kd=-1"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "ilc.kd" in bad.stderr and "allowed" in bad.stderr


def test_yaml_numbers_without_exponent_sign_are_numbers(tmp_path):
    """YAML 1.1 keeps 4.0e5 a string; ROS 2 reads a double: so do we."""
    f = tmp_path / "g.yaml"
    f.write_text("/**:\n  ros__parameters:\n    ilc:\n      kp: 4.0e5\n"
                 "    multi_freq:\n      amplitudes: [1e-1, 2.0e-1, 3e-1]\n")
    p = P.load("nominal", files=[str(f)])
    assert p["ilc.kp"] == 4.0e5 and p["multi_freq.amplitudes"] == [0.1, 0.2, 0.3]


@pytest.mark.parametrize("law", ["smc", "asmc", "ilc_asmc"])
def test_stable_without_the_hysteresis(law):
    """The hysteresis lowers the small-signal gain by up to alpha = 27 %: the loop must not rely on it."""
    p = P.load("nominal", overrides={"law": law, "hysteresis.enabled": False, "seed": 2})
    ms = list(run(p, 4))
    assert ms[-1].e_rms < 150e-9 and ms[-1].e_max < 600e-9
    assert ms[-1].e_rms <= ms[1].e_rms * 1.05


def test_the_loop_hook_sees_every_sample_and_the_encoder_metrics():
    p = P.load("nominal", overrides={"law": "ilc_asmc"})
    seen: list[tuple[LoopSample, ControllerState]] = []
    loop = ClosedLoop(p)
    res = list(loop.run(2, lambda s, ctrl: seen.append((s, ctrl.state())), encoder_metrics=True))
    assert [r.iteration for r in res] == [1, 2] and [r.revolution for r in res] == [1, 2]
    assert len(seen) == loop.samples == 10000 and [s.k for s, _ in seen] == list(range(10000))
    assert res[1].t_ns == 10000 * 100_000
    assert [r.true for r in res] == list(run(p, 2))                     # the experiment is this loop
    s, st = seen[-1]
    assert st.u == s.u and st.yd == s.yd and st.e == s.y_meas - s.yd and st.learned == 1
    assert res[1].encoder.e_rms == pytest.approx(res[1].true.e_rms, rel=0.05)
    # max_samples: stops inside the first iteration, which is not yielded
    short = ClosedLoop(p)
    assert list(short.run(3, max_samples=1200)) == [] and short.samples == 1200


def test_the_loop_takes_any_controller_and_plant():
    p = P.load("nominal", overrides={"law": "pid"})
    ctrl = Controller(p)
    loop = ClosedLoop(p, ctrl)
    assert loop.controller is ctrl
    assert list(loop.run(1))[0].true == list(run(p, 1))[0]
