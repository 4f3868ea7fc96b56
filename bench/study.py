"""Benchmark: how fast a study runs, in-process and in parallel.

    python bench/study.py [--repeat R] [--profile SECONDS] [--speed-only] [--no-cluster]

1. In-process speed of load-step-1pct (120 s simulated): the study's path (`studies.simulate`,
   kept in memory) and `vshp run --no-plots` (timeseries.csv and metrics.json written), as wall
   time and as this process's CPU time, each the median of R runs. On a shared machine the CPU
   time is the steadier figure (it leaves out the time other processes hold the cores), the
   wall time is what a user waits; both are printed with the load average, and the best CPU
   time of the R runs of `vshp run` as the in-process real-time factor.
2. `--profile SECONDS`: the top functions of a cProfile of one lockstep run that long.
3. The coarse sweep of `vshp study governor-tradeoff` (its designs and the MPC point) at
   --jobs 1, --jobs 2 and on a two-worker Dask LocalCluster (`--no-cluster` leaves it out),
   wall time each, with a check that all three wrote the same files.

Part 1 only (`--speed-only`) runs on any version of vshp_ros with `studies.simulate`, so the
same script measures a checkout before and after a change.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import inspect
import io
import logging
import os
import pstats
import statistics
import tempfile
import time
from pathlib import Path

from vshp_ros.cli import main as vshp
from vshp_ros.studies import simulate

SCENARIO = "load-step-1pct"
DURATION_S = 120.0


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def quiet(fn, *args):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


def timed(fn) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def speed(repeat: int) -> None:
    simulate(SCENARIO, {}, 1.0)  # imports and caches, outside the timing
    print(f"in-process speed, {SCENARIO}, {DURATION_S:.0f} s simulated, median of {repeat} ({load()})")
    with tempfile.TemporaryDirectory() as tmp:
        cases = {
            "studies.simulate (in memory)": lambda: simulate(SCENARIO, {}, DURATION_S),
        }
        if "record" in inspect.signature(simulate).parameters:  # since the study records the plant state only
            from vshp_ros.studies import STUDY_TOPICS

            cases["as a study records it"] = lambda: simulate(SCENARIO, {}, DURATION_S, STUDY_TOPICS)
        cases.update({
            "vshp run --no-plots (CSV)": lambda: quiet(vshp, ["run", SCENARIO, "--out", str(Path(tmp) / "run"),
                                                              "--overwrite", "--no-plots", "-q"]),
        })
        best: dict[str, float] = {}
        for name, fn in cases.items():
            walls, cpus = zip(*(timed(fn) for _ in range(repeat)), strict=True)
            wall, cpu = statistics.median(walls), statistics.median(cpus)
            print(f"  {name:30s} wall {wall:6.2f} s = {DURATION_S / wall:5.1f}x real time   "
                  f"cpu {cpu:6.2f} s = {DURATION_S / cpu:5.1f}x   (walls {', '.join(f'{w:.2f}' for w in walls)}; "
                  f"best cpu {min(cpus):.2f} s = {DURATION_S / min(cpus):.1f}x)")
            best[name] = min(cpus)
    print(f"  ({load()})")
    run = best["vshp run --no-plots (CSV)"]
    print(f"in-process real-time factor of {SCENARIO}: {DURATION_S / run:.1f}x (vshp run, the best CPU time of "
          f"{repeat}; on a shared machine the best is the nearest to an idle one)")


def profile(seconds: float, top: int = 15) -> None:
    simulate(SCENARIO, {}, 1.0)
    prof = cProfile.Profile()
    prof.enable()
    simulate(SCENARIO, {}, seconds)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    print(f"cProfile of a {seconds:g} s lockstep run of {SCENARIO} (top {top} by own time, {load()}):")
    print("\n".join(line for line in out.getvalue().splitlines() if line.strip()))


@contextlib.contextmanager
def local_cluster():
    """A two-worker Dask LocalCluster (one thread each) started for one run: its address."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.WARNING) as cluster:
        yield cluster.scheduler_address


def sweep(cluster: bool) -> None:
    from vshp_ros.studies import designs, governor_tradeoff, load_settings

    if cluster:
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("  (no Dask here: the LocalCluster run is left out; pip install '.[cluster]' for it)")
            cluster = False

    st = load_settings()
    n = len(designs(st.grid(coarse=True)))
    ways: dict[str, dict] = {"--jobs 1": {"jobs": 1}, "--jobs 2": {"jobs": 2}}
    print(f"coarse sweep of governor-tradeoff: {n} designs and the MPC point, 2 cases each")
    files = {}
    with tempfile.TemporaryDirectory() as tmp:
        runs = list(ways.items()) + ([("LocalCluster, 2 workers", {"scheduler": None})] if cluster else [])
        for name, how in runs:
            out = Path(tmp) / name.replace(" ", "_").replace(",", "")
            with local_cluster() if "scheduler" in how else contextlib.nullcontext() as address:
                if address is not None:
                    how = {"scheduler": address}
                before = load()
                wall, _ = timed(lambda out=out, how=how: governor_tradeoff(out, coarse=True, settings=st, **how))
            files[name] = [(out / f).read_bytes() for f in ("governor_tradeoff.csv", "governor_tradeoff.json")]
            note = ", start-up not counted" if "scheduler" in how else ""
            print(f"  {name:24s} wall {wall:6.1f} s   ({before} before, {load()} after{note})")
    same = all(v == next(iter(files.values())) for v in files.values())
    print(f"  files identical across the {len(files)} ways: {same} ({os.cpu_count()} cores)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", type=float, metavar="SECONDS", help="cProfile a lockstep run this long")
    ap.add_argument("--speed-only", action="store_true", help="part 1 only (in-process speed)")
    ap.add_argument("--no-cluster", action="store_true", help="leave out the Dask LocalCluster")
    args = ap.parse_args()
    if args.profile:
        profile(args.profile)
    speed(args.repeat)
    if not args.speed_only:
        sweep(not args.no_cluster)


if __name__ == "__main__":
    main()
