#!/usr/bin/env python3
"""Benchmark of the rclpy backend next to the dds backend (a benchmark, not a test): in one run
it prints, for the same scenario and duration,

- the real-time factor of the sync clock (ticks phase: tick 0 to the last commands, and with
  start-up), target for rclpy >= 3x;
- missed deadlines of the realtime clock at real-time factor 1 (target 0);
- each run's largest difference to the in-process lockstep run, and each node's CPU time;
- with --per-message: the CPU time per delivered message (a raw subscription of a lifecycle
  node fed at 1 kHz from another process) of rclpy's single- and two-thread executors and of
  the nodes' wait-set loop (rclpy_adapter/loop.py), the profile behind the figures;
- with --secure: the rclpy runs without and with SROS2 (`vshp run --secure`, Enforce) side by
  side, and the publish->receive latency of a 100 Hz topic between two processes, without and
  with security (the cost of DDS Security: authentication, encryption, access control).

    source /opt/ros/jazzy/env.sh && source <ws>/install/setup.bash
    python bench/rclpy.py                    # 20 s simulated per run, four runs
    python bench/rclpy.py --duration 60 --only sync
    python bench/rclpy.py --secure           # rclpy with and without SROS2, and the latency
    python bench/rclpy.py --only per-message # CPU per message: rclpy's executors, the nodes' loop

Each run is a `vshp run` child process, so this process loads neither rclpy nor cyclonedds
(they must never share a process). Cyclone is kept on loopback unless CYCLONEDDS_URI is set;
the domain is ROS_DOMAIN_ID or one derived from the pid. The machine's load average is printed:
figures on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from vshp_ros.exitcodes import EXIT_DEGRADED  # noqa: E402  (neither rclpy nor cyclonedds)
from vshp_ros.results import Timeseries  # noqa: E402
from vshp_ros.tracking import compare  # noqa: E402


def _table(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out = {}
    for col in rows[0]:
        try:
            out[col] = np.array([float(r[col]) for r in rows])
        except ValueError:
            continue
    return out


def _run(scenario: str, duration: float, out: Path, backend: str, clock: str = "sync",
         keystore: Path | None = None) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "vshp_ros.cli", "run", scenario, "--duration", str(duration), "--out", str(out),
           "--overwrite", "--no-plots", "-q", "--backend", backend, "--clock", clock]
    if keystore is not None:
        cmd += ["--secure", "--keystore", str(keystore)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO)
    if done.returncode not in (0, EXIT_DEGRADED):  # a degraded run (stale inputs, ...) is a figure too
        raise subprocess.CalledProcessError(done.returncode, cmd)
    return json.loads((out / "metrics.json").read_text()), time.perf_counter() - t0


PER_MESSAGE = """
import sys, time, rclpy
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode
from rclpy.qos import QoSProfile
from std_msgs.msg import Header
rclpy.init()
if sys.argv[1] == "pub":
    node = rclpy.create_node("vshp_bench_pub")
    pub = node.create_publisher(Header, "/vshp_bench", QoSProfile(depth=10))
    time.sleep(3.0)
    end = time.monotonic() + 8.0
    while time.monotonic() < end:
        pub.publish(Header())
        time.sleep(0.001)
else:
    # the entities of a node of the run: a lifecycle node (its services, the parameter services)
    node = LifecycleNode("vshp_bench_sub")
    got = [0]
    node.create_subscription(Header, "/vshp_bench", lambda _: got.__setitem__(0, got[0] + 1), QoSProfile(depth=100),
                             raw=True)
    if sys.argv[1] == "loop":
        from vshp_ros.transport.rclpy_adapter.loop import WaitLoop
        executor = WaitLoop(node, side=(node.default_callback_group,))
    else:
        executor = SingleThreadedExecutor() if sys.argv[1] == "single" else MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
    cpu0, end = time.process_time(), time.monotonic() + 13.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    cpu = time.process_time() - cpu0
    print(f"{got[0]} messages, {cpu:.2f} s CPU: {1e6 * cpu / max(1, got[0]):.0f} us per message")
    if sys.argv[1] == "loop":
        executor.shutdown()
"""

#: the loops --per-message compares: rclpy's executors (the nodes spun a two-thread one before
#: issue 16 item 8) and the nodes' wait-set loop (rclpy_adapter/loop.py)
LOOPS = {"single": "rclpy SingleThreadedExecutor", "multi": "rclpy MultiThreadedExecutor(2)",
         "loop": "vshp WaitLoop (the nodes')"}


def per_message() -> None:
    print("\n== per delivered message (raw std_msgs/Header at 1 kHz to a lifecycle node, 8 s), CPU of the "
          "receiving process")
    for kind, label in LOOPS.items():
        sub = subprocess.Popen([sys.executable, "-c", PER_MESSAGE, kind], stdout=subprocess.PIPE, text=True,
                               cwd=REPO)
        subprocess.run([sys.executable, "-c", PER_MESSAGE, "pub"], check=True)
        out, _ = sub.communicate(timeout=60)
        print(f"{label:32s} {out.strip()}  (load {os.getloadavg()[0]:.1f})")


LATENCY = """
import sys, time, rclpy
from rclpy.qos import QoSProfile
from std_msgs.msg import Header
rclpy.init()
node = rclpy.create_node(sys.argv[1])
if sys.argv[1] == "bench_pub":
    pub = node.create_publisher(Header, "/vshp_bench", QoSProfile(depth=10))
    time.sleep(3.0)
    end = time.monotonic() + 8.0
    while time.monotonic() < end:
        ns = time.monotonic_ns()
        msg = Header()
        msg.stamp.sec, msg.stamp.nanosec = divmod(ns, 10**9)
        pub.publish(msg)
        time.sleep(0.01)
else:
    lat = []
    def on(msg):
        lat.append((time.monotonic_ns() - (msg.stamp.sec * 10**9 + msg.stamp.nanosec)) * 1e-6)
    node.create_subscription(Header, "/vshp_bench", on, QoSProfile(depth=100))
    end = time.monotonic() + 13.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    lat.sort()
    if lat:
        print(f"{len(lat)} messages, p50 {lat[len(lat) // 2]:.3f} ms, p99 {lat[int(len(lat) * 0.99)]:.3f} ms")
    else:
        print("0 messages")
"""

def latency(keystore: Path | None) -> str:
    """Publish->receive latency of std_msgs/Header at 100 Hz between two processes."""
    env = dict(os.environ)
    args: dict[str, list[str]] = {"pub": [], "sub": []}
    if keystore is not None:
        from vshp_ros.transport.rclpy_adapter.security import Grant, policy_of

        policy = keystore.parent / "bench_policy.xml"
        policy.write_text(policy_of([Grant("/vshp_bench/pub", "bench_pub", ("/vshp_bench",), ()),
                                     Grant("/vshp_bench/sub", "bench_sub", (), ("/vshp_bench",))]))
        subprocess.run([sys.executable, "-m", "vshp_ros.transport.rclpy_adapter.keystore", str(keystore),
                        str(policy), "/vshp_bench/pub", "/vshp_bench/sub"], check=True, cwd=REPO)
        env.update({"ROS_SECURITY_KEYSTORE": str(keystore), "ROS_SECURITY_ENABLE": "true",
                    "ROS_SECURITY_STRATEGY": "Enforce"})
        args = {n: ["--ros-args", "--enclave", f"/vshp_bench/{n}"] for n in args}
    sub = subprocess.Popen([sys.executable, "-c", LATENCY, "bench_sub", *args["sub"]], stdout=subprocess.PIPE,
                           text=True, env=env)
    subprocess.run([sys.executable, "-c", LATENCY, "bench_pub", *args["pub"]], check=True, env=env)
    out, _ = sub.communicate(timeout=60)
    return out.strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="load-step-1pct")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of each run (default 20)")
    ap.add_argument("--only", choices=("sync", "realtime", "per-message"),
                    help="one clock's runs, or only the --per-message figures")
    ap.add_argument("--backends", default="rclpy,dds", help="comma-separated (default rclpy,dds)")
    ap.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    ap.add_argument("--per-message", action="store_true", help="also measure rclpy's CPU time per message")
    ap.add_argument("--secure", action="store_true",
                    help="rclpy without and with SROS2 side by side (in place of --backends), and the latency")
    args = ap.parse_args()
    os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vshp-bench-rclpy-"))
    print(f"rclpy bench: {args.scenario}, {args.duration:g} s simulated per run, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, runs in {out}")
    if args.only == "per-message":
        per_message()
        return 0
    _run(args.scenario, args.duration, out / "inproc", "inproc")
    ref = _table(out / "inproc" / "timeseries.csv")
    clocks = [c for c in ("sync", "realtime") if args.only in (None, c)]
    print(f"\n{'backend':11s} {'clock':9s} {'RTF ticks':>9s} {'RTF total':>9s} {'missed':>6s} {'timeouts':>8s} "
          f"{'max diff':>9s}  cpu s per node")
    keystore = out / "keystore" if args.secure else None
    variants = [("rclpy", None), ("rclpy+sros2", keystore)] if args.secure else \
        [(b, None) for b in args.backends.split(",")]
    for clock in clocks:
        for label, ks in variants:
            backend = label.split("+")[0]
            folder = out / f"{label}-{clock}"
            metrics, wall = _run(args.scenario, args.duration, folder, backend, clock, ks)
            t = metrics["transport"]
            ts = _table(folder / "timeseries.csv")
            n = min(len(ts["t"]), len(ref["t"]))
            diff = max(float(np.nanmax(np.abs(ts[c][:n] - ref[c][:n]))) for c in ref if c != "mpc_solve_ms" and c in ts)
            rtf = t.get("simulated_per_wall")
            cpu = t.get("cpu_s") or {n: e.get("cpu_s") for n, e in metrics.get("nodes", {}).items()}
            cpu_text = " ".join(f"{n.split('_')[0]} {v:.1f}" for n, v in cpu.items() if v is not None)
            print(f"{label:11s} {clock:9s} {'n/a' if rtf is None else f'{rtf:.2f}x':>9s} "
                  f"{args.duration / wall:8.2f}x {sum(t['missed_deadlines'].values()):6d} "
                  f"{sum(t['sync_timeouts'].values()):8d} {diff:9.2g}  {cpu_text}")
            if clock == "realtime":
                print(f"{'':22s} missed per node: {t['missed_deadlines']}")
                steps = {n: e.get("steps") for n, e in metrics.get("nodes", {}).items()}
                print(f"{'':22s} steps per node: {steps}")
                if "skipped_ticks" in t:  # rclpy; dds has them per node (metrics nodes.*.skipped_ticks)
                    print(f"{'':22s} skipped ticks: {t['skipped_ticks']}, caught up: {t.get('caught_up_ticks')}")
                tracking = compare(Timeseries.read_csv(out / "inproc" / "timeseries.csv"),
                                   Timeseries.read_csv(folder / "timeseries.csv"))
                print(f"{'':22s} tracks lockstep (vshp_ros/tracking.py): "
                      f"{'yes' if not tracking.failures() else 'no: ' + '; '.join(tracking.failures())}"
                      f"{'  (degraded)' if (metrics.get('degraded') or {}).get('degraded') else ''}")
    if args.per_message:
        per_message()
    if args.secure:
        print("\n== publish -> receive latency, std_msgs/Header at 100 Hz between two processes")
        print(f"without security: {latency(None)}")
        print(f"with SROS2 (Enforce, encrypted): {latency(keystore)}")
    print(f"\nload average now {os.getloadavg()[0]:.2f}. Targets: rclpy sync >= 3x (ticks); realtime at factor 1 "
          f"with 0 missed deadlines; sync max diff 0 (lockstep numbers; realtime differs by design).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
