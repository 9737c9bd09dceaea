"""Smoke test of the transport benchmark: it runs end to end and ends with its JSON line.

Small sample counts on an isolated domain; no timing is asserted (speed targets are
reported by the benchmark, never asserted in tests).
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

from rosutil import ROOT, isolated_env

KEYS = ("composed_rate", "composed_raw", "separate_rate", "separate_raw")


def _leftovers(pid: int) -> list[str]:
    """Processes still carrying the benchmark run's namespace (bench_*_<pid>) on their command line."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "bench_" in cmd and f"_{pid}" in cmd and "fts_" in cmd:
            found.append(f"{d.name}: {cmd}")
    return found


def test_bench_transport_smoke():
    env = isolated_env()
    proc = subprocess.Popen([sys.executable, "-m", "fts_control.bench.transport", "--samples", "2000",
                             "--warmup", "500", "--repeat", "1", "--json-only"], env=env, cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines, f"no output; stderr:\n{err[-3000:]}"
    result = json.loads(lines[-1])
    assert len(lines) == 1, out                      # --json-only: the JSON line alone
    for key in KEYS:
        value = result[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (key, result.get("errors"))
    assert proc.returncode == 0, err[-3000:]
    if os.path.isdir("/proc"):
        assert not _leftovers(proc.pid), _leftovers(proc.pid)
