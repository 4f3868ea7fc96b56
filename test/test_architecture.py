"""The layer contract (DESIGN.md §1) and lint are part of the test command."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_layers_hold():
    # beside this interpreter first: a venv that is not activated does not put it on PATH
    beside = Path(sys.executable).parent / "lint-imports"
    exe = str(beside) if beside.exists() else shutil.which("lint-imports")
    if exe is None:
        pytest.fail("import-linter is not installed: pip install -e '.[test]'")
    res = subprocess.run([exe, "--config", str(ROOT / ".importlinter")], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout


def test_ruff_passes():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "vshp_ros", "test", "bench"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr


BENCH = ROOT / "bench" / "rclpy.py"  # the rclpy backend's benchmark script (it never imports rclpy)


def test_no_rclpy_stand_in_in_the_tree():
    offenders = [p for p in ROOT.rglob("rclpy*") if ".git" not in p.parts and ".venv" not in p.parts
                 and p.suffix in ("", ".py") and p.name in ("rclpy", "rclpy.py")
                 and not (p == BENCH and "import rclpy" not in p.read_text())]
    assert not offenders, offenders
