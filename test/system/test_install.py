"""colcon build gives a real ament_python install whose executables start, run and stop on SIGINT."""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosutil import ROOT, isolated_env

COLCON = Path(sys.executable).with_name("colcon")
EXES = ["controller", "simulator", "supervisor", "cell", "experiment", "identify", "report"]


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    src = tmp_path_factory.mktemp("ws") / "src" / "fts_control"
    ignore = shutil.ignore_patterns(".venv", "build", "install", "log", ".git", "__pycache__", "*.egg-info",
                                    ".pytest_cache", ".hypothesis", "out")
    shutil.copytree(ROOT, src, ignore=ignore)
    ws = src.parent.parent
    listed = subprocess.run([str(COLCON), "list"], cwd=ws, capture_output=True, text=True, check=True).stdout
    assert "fts_control" in listed and "(ros.ament_python)" in listed
    r = subprocess.run([str(COLCON), "build"], cwd=ws, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return ws / "install" / "fts_control"


def _wait_or_dump(p, timeout):
    """Its exit code; a node still running after ``timeout`` s is sent SIGABRT, so that its log holds every
    thread's stack (PYTHONFAULTHANDLER: where the shutdown hung, seen once in a fresh-clone run)."""
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGABRT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        return f"no exit {timeout} s after SIGINT (stacks in the log)"


def installed_env(install):
    env = isolated_env()
    env["PYTHONFAULTHANDLER"] = "1"
    env.pop("FTS_CONFIG_DIR", None)          # the installed share/ must be enough
    site = next((install / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = str(site) + os.pathsep + env.get("PYTHONPATH", "")
    env["AMENT_PREFIX_PATH"] = str(install) + os.pathsep + env.get("AMENT_PREFIX_PATH", "")
    return env


def test_executables_are_installed_for_ros2_run(install):
    for exe in EXES:
        assert (install / "lib" / "fts_control" / exe).is_file(), exe
    share = install / "share" / "fts_control"
    assert (share / "package.xml").is_file() and (share / "launch" / "cell.launch.py").is_file()
    assert (share / "config" / "scenarios" / "nominal.yaml").is_file()
    assert (install.parent / "fts_control" / "share" / "ament_index" / "resource_index" / "packages"
            / "fts_control").exists()


def test_installed_nodes_run_and_stop_cleanly_on_sigint(install, tmp_path):
    env = installed_env(install)
    exe = install / "lib" / "fts_control"
    share = install / "share" / "fts_control" / "config" / "scenarios" / "nominal.yaml"
    args = ["--ros-args", "--params-file", str(share), "-p", "iterations:=0"]
    logs = {n: open(tmp_path / f"{n}.log", "w+") for n in ("controller", "simulator", "supervisor")}
    procs = {n: subprocess.Popen([str(exe / n)] + args, env=env, stdout=logs[n], stderr=subprocess.STDOUT)
             for n in logs}
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:       # the supervisor prints a row per finished iteration
            if (tmp_path / "supervisor.log").read_text().count("%") >= 2 * 2:
                break
            assert all(p.poll() is None for p in procs.values()), {n: (tmp_path / f"{n}.log").read_text()
                                                                   for n in logs}
            time.sleep(0.2)
        else:
            pytest.fail((tmp_path / "supervisor.log").read_text())
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        codes = {n: _wait_or_dump(p, 15) for n, p in procs.items()}
    for n in logs:
        text = (tmp_path / f"{n}.log").read_text()
        assert codes[n] == 0, (n, codes[n], text)
        assert "Traceback" not in text, text


def test_installed_cell_runs_the_main_job(install):
    env = installed_env(install)
    r = subprocess.run([str(install / "lib" / "fts_control" / "cell"), "--iterations", "2", "--controller", "pid"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [line for line in r.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 2
