"""Lockstep is exact at any load: with a CPU hog per core beside it, the separate-process cell gives the
offline experiment's per-iteration true e_max / e_rms to a relative 1e-9, also with +-5 % spindle ripple
(the offline side emulates the nodes' 200 Hz phase messages: fts_control.bench.lockstep_load)."""
import pytest
from rosutil import isolated_env

from fts_control.bench.lockstep_load import REL, compare, offline_as_cell, run_cell
from fts_control.core import params as P

ITER = 4


def test_separate_cell_with_ripple_and_two_cpu_hogs_equals_offline():
    ripple = 0.05
    env = isolated_env()
    ref = offline_as_cell(P.load("nominal", overrides={"law": "ilc_asmc", "spindle.ripple": ripple}), ITER)
    # hogs started and killed by run_cell around the run; it waits for the last iteration's metrics
    r = run_cell("separate", ripple, ITER, "axis_load", int(env["ROS_DOMAIN_ID"]), hogs=2, timeout=900.0)
    out = r["output"]
    assert r["rc"] == 0, out
    assert len(r["metrics"]) >= ITER, out
    dev, samples = compare(r["metrics"], ref)
    assert dev <= REL, (dev, out)
    assert samples == [m.samples for m in ref], samples       # the same iteration boundaries, sample for sample
    assert "!" not in "".join(line[:5] for line in out.splitlines()), out   # nothing lost, late or unlearned
    assert ref[-1].e_rms_nm == pytest.approx(r["metrics"][ITER]["e_rms_true_nm"], rel=REL)
