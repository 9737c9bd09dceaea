"""A rosbag2 recording of what the nodes really published; the report's numbers equal the supervisor's.

The recorder is started first and the cell waits for it (``--extra-subscribers 1``): no fixed pause for
discovery.  With ``--ack`` (and ``--ack-recorders 1``) it takes part in the lockstep credit, so the bag has
every sample whatever the load; without it, it is what ``ros2 bag record`` of the same topics is (every sample
once matched, iteration 1 complete only if its readers matched within the cell's settle).
"""
import json
import subprocess
import sys

import pytest
from rosutil import ROOT, isolated_env, start, stop

ITER = 4


@pytest.mark.parametrize("storage,ack", [("sqlite3", True), ("mcap", True), ("mcap", False)],
                         ids=["sqlite3-ack", "mcap-ack", "mcap"])
def test_report_of_a_recorded_cell_matches_the_supervisor(tmp_path, storage, ack):
    env = isolated_env()
    bag = tmp_path / "run"
    rec = start("fts_control.ros.bag_record", [str(bag), "--namespace", "rec", "--iterations", str(ITER),
                                               "--storage", storage, "--timeout", "900"] + (["--ack"] if ack else []),
                env)
    cell = start("fts_control.ros.cell", ["--iterations", str(ITER), "--namespace", "rec", "--separate",
                                          "--extra-subscribers", "1"] + (["--ack-recorders", "1"] if ack else []),
                 env)
    try:
        out, _ = cell.communicate(timeout=900)      # the cell ends by itself after ITER iterations
        rec_out, _ = rec.communicate(timeout=300)   # the recorder after the metrics of ITER
    finally:
        stop(cell, rec)
    assert cell.returncode == 0, out
    assert rec.returncode == 0, rec_out
    r = subprocess.run([sys.executable, "-m", "fts_control.tools.report", str(bag), "--json", "--out",
                        str(tmp_path / "fig")], capture_output=True, text=True, cwd=str(ROOT), env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    rows = {d["iteration"]: d for d in lines if "iteration" in d and d.get("status") == "complete"}
    # an acknowledging recorder: from the first sample, iteration 1 complete.  One that cannot acknowledge
    # (ros2 bag record) relies on DDS matching within the cell's settle after it is seen in the graph: on a
    # starved host (load 15 here) its reader matched ~800 samples late, so only iterations 2.. are sure
    first = 1 if ack else 2
    assert set(range(first, ITER + 1)) <= set(rows), r.stdout
    for i in range(first, ITER + 1):
        d = rows[i]
        assert d["samples"] == 5000
        assert d["e_rms_nm"] == pytest.approx(d["supervisor_e_rms_nm"], rel=1e-9)
        assert d["e_max_nm"] == pytest.approx(d["supervisor_e_max_nm"], rel=1e-9)
        assert d["e_rms_true_nm"] == pytest.approx(d["supervisor_e_rms_true_nm"], rel=1e-9)
    figs = sorted(p.name for p in (tmp_path / "fig").glob("*.png"))
    assert {"tracking.png", "error_iterations.png", "metrics_vs_iteration.png", "control_voltage.png",
            "eta_hat.png"} <= set(figs)
