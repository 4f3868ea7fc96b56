#!/usr/bin/env python3
"""Fault figures of the dds transport (a benchmark, not a test): prints, over --repeat runs,

1. how much simulated time a SIGKILL of the recorder loses (realtime, rtf 1; target <= ~1 s):
   the wall time of the kill since t0 against the last stamp in the recovered bag;
2. what a stopped recorder costs a sync run (SIGSTOP for --stall seconds): messages lost
   (target 0) and the run's wall time against the same run without a stall.

    python bench/dds_faults.py                # 3 kills, 1 stall (about 2 minutes)
    python bench/dds_faults.py --repeat 5 --stall 6

Cyclone is pinned to loopback unless CYCLONEDDS_URI is set; the domain is ROS_DOMAIN_ID or
one derived from the pid. Run folders are kept under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

LOOPBACK = f"file://{REPO / 'config' / 'cyclonedds-loopback.xml'}"


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.setdefault("CYCLONEDDS_URI", LOOPBACK)
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    return env


def _wait(path: Path, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise SystemExit(f"{path} did not appear within {timeout_s} s")
        time.sleep(0.05)


def _start(out: Path, *args: str) -> tuple[subprocess.Popen, Path, dict]:
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--backend", "dds",
                             "--out", str(out), "-q", "--no-plots", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    partial = out.with_name(out.name + ".partial")
    _wait(partial / "logs" / "running")
    return proc, partial, json.loads((partial / "logs" / "pids.json").read_text())


def kill_loss(out: Path, after_s: float) -> float:
    """Simulated seconds between the recorder's SIGKILL and the last message it kept."""
    from vshp_ros import bag
    from vshp_ros import messages as m

    proc, partial, pids = _start(out, "--clock", "realtime", "--duration", "60")
    t0 = float((partial / "logs" / "running").read_text())
    time.sleep(after_s)
    killed = time.time()
    os.kill(pids["recorder"], signal.SIGKILL)
    proc.communicate(timeout=120)
    bag.recover(partial / "bag")
    last = max(m.stamp_ns(msg) for _, msg in bag.read_messages(partial / "bag", ["/vshp/plant/measurement"]))
    return (killed - t0) - last * 1e-9


def stall(out: Path, stall_s: float, duration_s: float) -> dict:
    proc, partial, pids = _start(out, "--clock", "sync", "--duration", repr(duration_s))
    if stall_s > 0:
        time.sleep(1.0)
        os.kill(pids["recorder"], signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(pids["recorder"], signal.SIGCONT)
    _, err = proc.communicate(timeout=600)
    folder = out if proc.returncode == 0 else partial
    metrics = json.loads((folder / "metrics.json").read_text()) if proc.returncode == 0 else \
        json.loads((partial / "failure.json").read_text()).get("metrics", {})
    tr = metrics.get("transport", {})
    return {"exit": proc.returncode, "lost": tr.get("recorder", {}).get("lost"), "run_wall_s": tr.get("run_wall_s"),
            "stderr": err.decode(errors="replace").strip()[-300:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stall", type=float, default=4.0, help="seconds the recorder is stopped (default 4)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the stall runs (default 20)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="vshp-faults-"))
    print(f"load average {os.getloadavg()[0]:.1f}; runs in {out}")
    losses = [kill_loss(out / f"kill{i}", 3.0 + i) for i in range(args.repeat)]
    print("recorder SIGKILL, realtime rtf 1: simulated seconds lost " + ", ".join(f"{x:.2f}" for x in losses)
          + f" (max {max(losses):.2f}; flush every dds_transport.recorder_flush_s)")
    base = stall(out / "nostall", 0.0, args.duration)
    stalled = stall(out / "stall", args.stall, args.duration)
    print(f"sync {args.duration:.0f} s, no stall: exit {base['exit']}, lost {base['lost']}, "
          f"run {base['run_wall_s']:.1f} s wall")
    print(f"sync {args.duration:.0f} s, recorder stopped {args.stall:.0f} s: exit {stalled['exit']}, "
          f"lost {stalled['lost']}, run {stalled['run_wall_s'] or float('nan'):.1f} s wall")
    if stalled["exit"] != 0:
        print("  " + stalled["stderr"])
    print(f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
