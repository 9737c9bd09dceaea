"""Lint is part of the suite, as in the ROS 2 packages (ament_flake8/pep257): ruff with the repo's ruff.toml."""
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_passes_on_the_package_and_the_tests():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is not installed: ./scripts/setup installs it from requirements-dev.txt"
    r = subprocess.run([ruff, "check", "--no-cache", "fts_control", "fts_sim", "test", "launch", "setup.py"],
                       cwd=str(ROOT), capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
