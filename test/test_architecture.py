"""The layer contract (DESIGN.md §1) and lint are part of the test command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_layers_hold():
    # The console script sits beside sys.executable in a venv that need not be activated (so not
    # on PATH); running import-linter's CLI as a module needs neither.
    try:
        import importlinter  # noqa: F401
    except ImportError:
        pytest.fail("import-linter is not installed: pip install -e '.[test]'")
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    res = subprocess.run([sys.executable, "-c", code, "--config", str(ROOT / ".importlinter")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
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
