"""The control core and the plant import and run without rclpy (the nodes are thin shells)."""
import subprocess
import sys

CORE = ["fts_control.model", "fts_control.laws", "fts_control.ilc", "fts_control.observer",
        "fts_control.controller", "fts_control.safety", "fts_control.persistence", "fts_control.reference",
        "fts_control.toolpath_table", "fts_control.metrics", "fts_control.params", "fts_control.experiment",
        "fts_control.spindle_phase", "fts_control.identify", "fts_sim.plant", "fts_sim.disturbance"]


def test_core_imports_no_rclpy():
    code = ("import sys\n" + "".join(f"import {m}\n" for m in CORE)
            + "from fts_control import params, experiment\n"
            + "list(experiment.run(params.load('nominal', overrides={'law': 'ilc_asmc'}), 1))\n"
            + "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py', 'sensor_msgs')]\n"
            + "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
