"""Benchmark: the plant simulator alone, 120 s open-loop load step, in-process.

    python bench/plant.py [--substeps N] [--repeat R]
"""

from __future__ import annotations

import argparse
import statistics
import time

from vshp_ros.config import resolve
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.inproc import LockstepRuntime


def once(substeps: int) -> float:
    scenario, cfg = resolve("open-loop-load-step", {"plant_simulator.substeps": substeps})
    nodes = create_nodes(cfg, scenario)
    start = time.perf_counter()
    LockstepRuntime(nodes, 0.01, None).run(int(round(scenario.duration_s / 0.01)))
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--substeps", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    times = [once(args.substeps) for _ in range(args.repeat)]
    med = statistics.median(times)
    print(f"plant_simulator, 120 s load step, {args.substeps} RK4 substeps/tick, 12001 ticks")
    print(f"  wall time: median {med:.3f} s, min {min(times):.3f} s, max {max(times):.3f} s "
          f"({args.repeat} runs) -> {120.0 / med:.0f}x real time, {med / 12001 * 1e6:.1f} us/tick")


if __name__ == "__main__":
    main()
