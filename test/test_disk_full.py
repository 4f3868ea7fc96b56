"""A full disk is a clear error and keeps what fits (issue 17 item 4), on a 3 MB tmpfs the
test mounts itself (root; skipped with the reason where mount is not permitted).

Each case: exit 1 with one line "no space left on DEVICE while writing FILE at t = ...";
failure.json valid and small; metrics.json valid or absent, never 0 bytes; timeseries.csv
whole rows only; no lock left; the bag's `--recover` says what it needs."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from vshp_ros.diskspace import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^vshp: run failed: no space left on tmpfs \((?P<mnt>[^)]+)\) while writing (?P<file>\S+) "
                  r"at t = (?P<t>[0-9.]+ s|\?)")


@pytest.fixture
def tmpfs():
    mnt = Path(tempfile.mkdtemp(prefix="vshp-tmpfs-"))
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        mnt.rmdir()
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or res.returncode}): not root, or no "
                    "CAP_SYS_ADMIN in this container")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
        mnt.rmdir()


def vshp(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})


def check_kept(proc: subprocess.CompletedProcess, out: Path, file_part: str) -> tuple[Path, float | None]:
    """The one line, and what the run folder kept; (partial, t of the line)."""
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    mt = LINE.match(lines[0])
    assert mt and file_part in mt["file"], lines[0]
    partial = out.with_name(out.name + ".partial")
    assert not out.with_name(out.name + ".lock").exists()
    failure = partial / "failure.json"
    assert 0 < failure.stat().st_size < 8192
    note = json.loads(failure.read_text())
    assert note["error"] == "DiskFull" and note["message"] in lines[0]
    metrics = partial / "metrics.json"
    if metrics.exists():
        assert json.loads(metrics.read_text())["ticks"] > 0
    assert not [p for p in partial.iterdir() if p.name.startswith(".")]  # no reserve or temporary files left
    csv = (partial / "timeseries.csv").read_bytes()
    assert csv.endswith(b"\r\n")  # whole rows only
    t = None if mt["t"] == "?" else float(mt["t"][:-2])
    if t is not None and csv.count(b"\n") > 1:
        last = csv.rstrip(b"\r\n").rsplit(b"\n", 1)[-1]
        assert float(last.split(b",")[0]) == pytest.approx(t, abs=1e-3) or "bag" in file_part
    return partial, t


def test_inproc_run_that_fills_the_disk(tmpfs):
    out = tmpfs / "run"
    proc = vshp("run", "load-step-1pct", "--duration", "120", "--out", str(out), "-q")
    partial, t = check_kept(proc, out, "timeseries.csv")
    assert t is not None and 10 < t < 120
    metrics = json.loads((partial / "metrics.json").read_text())
    assert metrics["duration_s"] == pytest.approx(t)  # the metrics are those of the rows kept
    rerun = vshp("run", "load-step-1pct", "--duration", "1", "--out", str(out), "-q", "--overwrite", "--no-plots")
    assert rerun.returncode == 0, rerun.stderr  # nothing blocks the next run once there is room


def test_a_disk_full_from_the_start_leaves_nothing(tmpfs):
    fill = tmpfs / "fill"
    with fill.open("wb") as f, pytest.raises(OSError):
        while True:
            f.write(b"\0" * 65536)
            f.flush()
    out = tmpfs / "run"
    proc = vshp("run", "load-step-1pct", "--duration", "1", "--out", str(out), "-q")
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert LINE.match(proc.stderr) and "nothing was run" in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmpfs.iterdir()) == ["fill"]  # no 0-byte lock, no .partial


def test_metrics_are_written_whole_or_not_at_all(tmpfs):
    path = tmpfs / "metrics.json"
    atomic_write_text(path, '{"old": true}\n')
    with pytest.raises(OSError):
        atomic_write_text(path, "x" * (4 << 20))  # more than the disk holds
    assert path.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmpfs.iterdir()) == ["metrics.json"]


def test_dds_sync_run_that_fills_the_disk_and_its_bag(tmpfs, tmp_path):
    from test_dds_support import dds_environment

    out = tmpfs / "run"
    with dds_environment():
        proc = vshp("run", "load-step-1pct", "--backend", "dds", "--clock", "sync", "--duration", "60",
                    "--out", str(out), "-q")
    partial, t = check_kept(proc, out, "bag")
    assert t is not None and 5 < t < 60
    bag = partial / "bag"
    rec = vshp("bag-info", "--recover", str(bag))  # no room to write the recovered bag: says what it needs
    assert rec.returncode == 2 and len(rec.stderr.strip().splitlines()) == 1, rec.stderr
    assert re.search(r"needs about [0-9.]+ MB free on tmpfs", rec.stderr) and (bag / "bag.mcap").exists()
    copy = tmp_path / "bag"
    shutil.copytree(bag, copy)
    rec = vshp("bag-info", "--recover", str(copy))
    assert rec.returncode == 0, rec.stderr
    res = vshp("results", str(copy), "--out", str(tmp_path / "res"), "--scenario", "load-step-1pct", "--no-plots")
    assert res.returncode == 0, res.stderr
    metrics = json.loads((tmp_path / "res" / "metrics.json").read_text())
    assert t - 2.0 < metrics["duration_s"] <= t + 1e-3  # recovered up to about where the disk filled
