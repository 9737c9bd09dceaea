"""A rosbag2 recording of what the nodes really published; the report's numbers equal the supervisor's."""
import json
import subprocess
import sys
import time

import pytest

from rosutil import ROOT, isolated_env, start, stop


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_report_of_a_recorded_cell_matches_the_supervisor(tmp_path, storage):
    env = isolated_env()
    bag, ready = tmp_path / "run", tmp_path / "ready"
    rec = start("fts_control.ros.bag_record", [str(bag), "--namespace", "rec", "--iterations", "4", "--storage", storage,
                                           "--ready-file", str(ready), "--timeout", "120"], env)
    t_end = time.monotonic() + 30
    while not ready.exists() and time.monotonic() < t_end:
        time.sleep(0.1)
    time.sleep(2.0)                       # let discovery match the recorder before the run starts
    cell = start("fts_control.ros.cell", ["--iterations", "4", "--namespace", "rec", "--separate"], env)
    try:
        out, _ = cell.communicate(timeout=120)
        rec.wait(timeout=60)
    finally:
        stop(cell, rec)
    assert cell.returncode == 0, out
    r = subprocess.run([sys.executable, "-m", "fts_control.tools.report", str(bag), "--json", "--out", str(tmp_path / "fig")],
                       capture_output=True, text=True, cwd=str(ROOT), env=env, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    rows = {d["iteration"]: d for d in lines if "iteration" in d and d.get("status") == "complete"}
    assert {2, 3, 4} <= set(rows), r.stdout
    for i in (2, 3, 4):
        d = rows[i]
        assert d["samples"] == 5000
        assert d["e_rms_nm"] == pytest.approx(d["supervisor_e_rms_nm"], rel=1e-9)
        assert d["e_max_nm"] == pytest.approx(d["supervisor_e_max_nm"], rel=1e-9)
        assert d["e_rms_true_nm"] == pytest.approx(d["supervisor_e_rms_true_nm"], rel=1e-9)
    figs = sorted(p.name for p in (tmp_path / "fig").glob("*.png"))
    assert {"tracking.png", "error_iterations.png", "metrics_vs_iteration.png", "control_voltage.png",
            "eta_hat.png"} <= set(figs)
