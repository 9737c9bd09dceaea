"""The whole cell over real DDS: per-iteration numbers equal the offline experiment's.

Three nodes as separate processes on an isolated domain, and again composed in one
process; the test process listens to the ``metrics`` topic as any tool would.
"""
import math

import pytest

from fts_control import params as P
from fts_control.experiment import run
from rosutil import Probe, isolated_env, start, stop

ITER = 3


def offline(law: str, scenario: str = "nominal"):
    return list(run(P.load(scenario, overrides={"law": law}), ITER))


def run_cell(env, extra, namespace="axis_z", timeout=120.0):
    from sensor_msgs.msg import JointState
    from fts_control import rt
    probe = Probe(env)
    got = {}
    probe.node.create_subscription(JointState, f"/{namespace}/metrics",
                                   lambda m: got.setdefault(int(m.position[0]), dict(zip(m.name, m.position))),
                                   rt.QOS_METRICS)
    cell = start("fts_control.cell", ["--iterations", str(ITER), "--namespace", namespace] + extra, env)
    try:
        probe.spin_until(lambda: len(got) >= ITER or cell.poll() is not None, timeout)
        probe.spin_until(lambda: len(got) >= ITER, 5.0)
        out, _ = cell.communicate(timeout=30)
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
        assert g["e_rms_true_nm"] == pytest.approx(m.e_rms_nm, rel=1e-6), out
        assert g["e_max_true_nm"] == pytest.approx(m.e_max_nm, rel=1e-6), out
        # the encoder adds its 1 nm noise and 1.2 nm steps: within 1 % of the truth here
        assert g["e_rms_nm"] == pytest.approx(m.e_rms_nm, rel=0.01)


@pytest.mark.parametrize("law", ["ilc_asmc", "pid"])
def test_separate_processes_equal_offline(law):
    got, out = run_cell(isolated_env(), ["--separate", "--controller", law])
    check_equal(got, offline(law), out)


def test_composed_equals_offline():
    got, out = run_cell(isolated_env(), ["--controller", "ilc_asmc"])
    check_equal(got, offline("ilc_asmc"), out)
    assert "samples/s" in out and "composed" in out


def test_two_namespaced_cells_in_one_domain_do_not_cross():
    env = isolated_env()
    a = start("fts_control.cell", ["--iterations", "2", "--namespace", "axis_a", "--controller", "pid"], env)
    b = start("fts_control.cell", ["--iterations", "2", "--namespace", "axis_b", "--controller", "ilc_asmc"], env)
    try:
        out_a, _ = a.communicate(timeout=120)
        out_b, _ = b.communicate(timeout=120)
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
