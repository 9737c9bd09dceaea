"""The layers: the core, the plant and the offline tools import and run without rclpy.

Only ``fts_control.ros`` (and the campaign and benchmarks, which drive node processes) may
import rclpy; the nodes are thin shells over the same core the offline experiment runs.
"""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROS_ONLY = ("rclpy", "rosidl_runtime_py", "sensor_msgs", "std_msgs", "std_srvs", "diagnostic_msgs",
            "rosgraph_msgs", "rcl_interfaces", "lifecycle_msgs", "builtin_interfaces")
NO_ROS_DIRS = ("fts_control/core", "fts_control/tools", "fts_sim")


def _modules(folder: str) -> list[str]:
    return [".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for p in sorted((ROOT / folder).rglob("*.py"))]


def _imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_module_outside_ros_imports_rclpy_in_its_source():
    offenders = {}
    for folder in NO_ROS_DIRS:
        for p in (ROOT / folder).rglob("*.py"):
            bad = _imported_roots(p) & set(ROS_ONLY)
            if bad:
                offenders[str(p.relative_to(ROOT))] = sorted(bad)
    assert not offenders, offenders


def test_core_tools_and_plant_import_and_run_without_rclpy():
    mods = [m for f in NO_ROS_DIRS for m in _modules(f)]
    assert "fts_control.core.controller" in mods and "fts_sim.plant" in mods
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "from fts_control.core import params\nfrom fts_control.tools import experiment\n"
            + "list(experiment.run(params.load('nominal', overrides={'law': 'ilc_asmc'}), 1))\n"
            + f"bad = [m for m in sys.modules if m.split('.')[0] in {ROS_ONLY!r}]\n"
            + "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
