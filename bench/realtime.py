#!/usr/bin/env python3
"""Realtime mode against lockstep (a benchmark, not a test): repeated `--backend dds --clock
realtime` runs of one scenario, each compared with the in-process lockstep run (the figures and
bounds of vshp_ros/tracking.py), with the missed deadlines, skipped ticks, PLL holds and the
machine's load average. Targets: 0 missed deadlines at factor 1 on an idle machine; under load,
every run within the tracking bounds.

    python bench/realtime.py                       # 3 runs of 30 s of the 1 % load step
    python bench/realtime.py --runs 5 --duration 120
    python bench/realtime.py --scenario load-step-4pct --rtf 1
    python bench/realtime.py --gc auto             # Python's own collector (before: GC pauses mid-step)
    python bench/realtime.py --rt-priority 50      # SCHED_FIFO + mlockall (where the OS allows)

Per node it prints the missed deadlines with their causes (transport/realtime.MISS_CAUSES:
gc_pause, late_wakeup, preempted, long_step), the longest GC pause and the wake-up lateness p99;
per run, the share of CPU time the hypervisor gave to other guests (steal, bench/machine.py).

Cyclone is pinned to loopback unless CYCLONEDDS_URI is set; the domain is ROS_DOMAIN_ID or one
derived from the pid. Each run's folder is kept under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import CpuTimes, steal_pct

# Cyclone DDS on loopback only: the configuration the package installs for users
LOOPBACK_URI = (Path(__file__).resolve().parent.parent / "config" / "cyclonedds-loopback.xml").as_uri()


def one_run(scenario: str, duration: float, rtf: float, out: Path, lock_ts, gc_mode: str = "idle",
            rt_priority: int = 0) -> dict:
    from vshp_ros.orchestrator import RunRequest, run
    from vshp_ros.tracking import compare

    load_before, cpu_before = os.getloadavg(), CpuTimes.now()
    res = run(RunRequest(scenario, out, backend="dds", clock="realtime", duration_s=duration,
                         realtime_factor=rtf, plots=False, overwrite=True,
                         overrides={"dds_transport.realtime_gc": gc_mode}, rt_priority=rt_priority))
    load_after, cpu_after = os.getloadavg(), CpuTimes.now()
    tr = compare(lock_ts, res.timeseries)
    t = res.metrics["transport"]
    nodes = res.metrics["nodes"]
    pll = nodes.get("pll_estimator", {})
    plant = nodes.get("plant_simulator", {})
    steps = sum(n.get("steps", 0) for n in nodes.values())
    return {
        "tracking": tr.as_dict(), "failures": tr.failures(),
        "missed_deadlines": sum(t["missed_deadlines"].values()), "missed_by_node": t["missed_deadlines"],
        "skipped_ticks": sum(n.get("skipped_ticks", 0) for n in nodes.values()), "steps": steps,
        "pll_held": pll.get("held_steps"), "pll_steps": pll.get("steps"),
        "pll_skipped_samples": pll.get("skipped_samples"), "pll_relocks": pll.get("relocks"),
        "kf_predict_only": nodes.get("kalman_filter", {}).get("predict_only_steps"),
        "plant_held_commands": plant.get("held_command_steps"), "plant_catch_ups": plant.get("catch_ups"),
        "applied_violations": {k: v for k, v in res.metrics["violations"]["applied"].items()
                               if k != "max_abs_dg_ref_per_window"},
        "per_node": {n: {"missed": e.get("missed_deadlines", 0), "steps": e.get("steps", 0),
                         "causes": e.get("miss_causes", {}),
                         "gc_max_ms": (e.get("gc") or {}).get("pause_ms", {}).get("max"),
                         "gc_collections": (e.get("gc") or {}).get("collections"),
                         "wake_late_p99_ms": (e.get("start_lateness_ms") or {}).get("p99"),
                         "wake_late_max_ms": (e.get("start_lateness_ms") or {}).get("max")}
                     for n, e in nodes.items()},
        "load_before": load_before, "load_after": load_after, "steal_pct": steal_pct(cpu_before, cpu_after),
        "out": str(res.out),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="load-step-1pct")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run (default 30)")
    ap.add_argument("--rtf", type=float, default=1.0, help="real-time factor (default 1)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the runs (default: a temporary one)")
    ap.add_argument("--gc", choices=("idle", "auto"), default="idle",
                    help="dds_transport.realtime_gc: idle (collections between steps, default) or auto (Python's)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N", help="SCHED_FIFO priority (default 0: off)")
    ap.add_argument("--json", type=Path, default=None, help="also write every figure here")
    args = ap.parse_args()
    os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_URI)
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    out = args.out or Path(tempfile.mkdtemp(prefix="vshp-bench-realtime-"))

    from vshp_ros.orchestrator import RunRequest, run
    from vshp_ros.tracking import MAX_ABS_DP_G, MAX_REL_ERROR, MAX_STD_RATIO

    lock = run(RunRequest(args.scenario, out / "lockstep", duration_s=args.duration, plots=False, overwrite=True))
    print(f"== realtime against lockstep: {args.scenario}, {args.duration:.0f} s simulated, factor {args.rtf:g}, "
          f"{args.runs} runs, gc {args.gc}, rt priority {args.rt_priority or 'off'} "
          f"(bounds: |dP_g| <= {MAX_ABS_DP_G}, std ratio <= {MAX_STD_RATIO}, "
          f"dP_g(2 s) and peak |df| within {100 * MAX_REL_ERROR:.0f} %)")
    print(f"   lockstep: dP_g(2 s) {lock.metrics['paper']['p_g_change_at_2s']:+.4f} pu, peak |df| "
          f"{lock.metrics['paper']['peak_abs_delta_f_pct']:.4f} %")
    head = (f"{'run':>3} {'load 1m':>11} {'max|dPg|':>9} {'std x':>6} {'dPg2s err':>9} {'pk df err':>9} "
            f"{'tracks':>6} {'missed':>10} {'skipped':>7} {'PLL held':>12} {'plant held cmd':>14} {'catch-ups':>9}")
    print(head)
    rows = []
    for i in range(args.runs):
        r = one_run(args.scenario, args.duration, args.rtf, out / f"realtime-{i}", lock.timeseries, args.gc,
                    args.rt_priority)
        rows.append(r)
        tr = r["tracking"]
        held = f"{r['pll_held']}/{r['pll_steps']}" if r["pll_steps"] else "n/a"
        print(f"{i:>3} {r['load_before'][0]:>5.2f}-{r['load_after'][0]:<5.2f} {tr['max_abs_dp_g']:>9.4f} "
              f"{tr['std_ratio']:>6.2f} {100 * tr['dp_g_2s_rel_error']:>8.2f}% {100 * tr['peak_df_rel_error']:>8.2f}% "
              f"{'yes' if not r['failures'] else 'NO':>6} {r['missed_deadlines']:>4}/{r['steps']:<5} "
              f"{r['skipped_ticks']:>7} {held:>12} {r['plant_held_commands']!s:>14} {r['plant_catch_ups']!s:>9}")
        if r["steal_pct"] is not None:
            print(f"      CPU time the hypervisor gave elsewhere (steal) during the run: {r['steal_pct']:.1f} %")
        for name, e in r["per_node"].items():
            causes = ", ".join(f"{c} {n}" for c, n in sorted(e["causes"].items())) or "-"
            gc_max = "n/a" if e["gc_max_ms"] is None else f"{e['gc_max_ms']:.2f} ms"
            late = "n/a" if e["wake_late_p99_ms"] is None else \
                f"{e['wake_late_p99_ms']:.2f}/{e['wake_late_max_ms']:.1f} ms"
            print(f"      {name:16s} missed {e['missed']:>4}/{e['steps']:<6} causes: {causes:40s} "
                  f"GC max {gc_max} ({e['gc_collections']} collections), wake-up late p99/max {late}")
        for f in r["failures"]:
            print(f"      outside the bounds: {f}")
        if any(r["applied_violations"].values()):
            print(f"      applied violations: {r['applied_violations']}")
    n_ok = sum(1 for r in rows if not r["failures"])
    print(f"   {n_ok} of {len(rows)} runs track lockstep; missed deadlines "
          f"{sum(r['missed_deadlines'] for r in rows)} of {sum(r['steps'] for r in rows)} steps; runs in {out}")
    if args.json:
        args.json.write_text(json.dumps({"scenario": args.scenario, "duration_s": args.duration, "rtf": args.rtf,
                                         "runs": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
