"""Benchmark of the MPC step (a benchmark, not a test).

    python bench/mpc.py [--scenario load-step-1pct] [--solver daqp|osqp]

1. Runs the scenario in-process (every node, lockstep) and times each MPC step: linearise
   (stationary point, Jacobians, discretisation), build (the QP matrices) and solve; prints
   p50/p99/max, iterations and failures.
2. Re-solves the recorded QPs through DAQP (condensed, warm and cold), OSQP (sparse, set up once
   and updated, warm-started), quadprog and PIQP (condensed, through qpsolvers), checks that the
   solutions agree with the default path's and meet every hard constraint, and prints each
   path's solve time as a ratio to the default's.

Importing vshp_ros sets OPENBLAS_NUM_THREADS=1 unless the environment sets it (multithreaded
OpenBLAS makes small scipy.linalg calls cost milliseconds on 2-core machines); the figure is
printed with the results.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import sys
import time

import numpy as np

from vshp_ros.config import resolve
from vshp_ros.control.mpc.condensed import CondensedQp
from vshp_ros.control.mpc.qp import violations
from vshp_ros.control.mpc.solvers import DaqpPath, OsqpPath
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.inproc import LockstepRuntime

PARSER = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
PARSER.add_argument("--scenario", default="load-step-1pct")
PARSER.add_argument("--solver", choices=("daqp", "osqp"), default=None, help="override solver.name")
ARGS = PARSER.parse_args() if __name__ == "__main__" else PARSER.parse_args([])


def pct(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"p50 {np.percentile(v, 50):7.3f}  p99 {np.percentile(v, 99):7.3f}  max {v.max():7.3f}"


def run_closed_loop():
    overrides = {"mpc_controller.solver.name": ARGS.solver} if ARGS.solver else {}
    scenario, cfg = resolve(ARGS.scenario, overrides)
    nodes = create_nodes(cfg, scenario)
    mpc = next(n for n in nodes if n.name == "mpc_controller")
    ctl = mpc.controller
    rec = {"linearise_ms": [], "build_ms": [], "data": [], "results": []}
    linearise, solve = ctl.linearise, ctl.path.solve

    def timed_linearise(inp, omega_ref):
        t0 = time.perf_counter()
        data = linearise(inp, omega_ref)
        rec["linearise_ms"].append((time.perf_counter() - t0) * 1e3)
        rec["data"].append(copy.deepcopy(data))
        return data

    def recorded_solve(data):
        res = solve(data)
        rec["build_ms"].append(res.build_ms)
        rec["results"].append(res)
        return res

    ctl.linearise, ctl.path.solve = timed_linearise, recorded_solve
    tick = 0.01
    t0 = time.perf_counter()
    LockstepRuntime(nodes, tick, None).run(int(round(scenario.duration_s / tick)))
    wall = time.perf_counter() - t0
    return mpc, ctl, rec, wall


def daqp_cold(settings):
    return dataclasses.replace(settings, daqp=dataclasses.replace(settings.daqp, warm_start=False))


def dense_reference_paths():
    """quadprog and PIQP on the condensed QP through qpsolvers (inequality form G z ≤ h)."""
    import qpsolvers

    def solver(name):
        def solve(qp):
            eye = np.eye(len(qp.f))
            a = np.vstack((eye, qp.a))
            lo, hi = np.concatenate((qp.zlo, qp.lo)), np.concatenate((qp.zhi, qp.hi))
            fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)  # one-sided rows only: G z ≤ h
            g = np.vstack((a[fin_hi], -a[fin_lo]))
            h = np.concatenate((hi[fin_hi], -lo[fin_lo]))
            t0 = time.perf_counter()
            z = qpsolvers.solve_qp(qp.h, qp.f, g, h, solver=name)
            return z, (time.perf_counter() - t0) * 1e3
        return solve

    return {name: solver(name) for name in ("quadprog", "piqp") if name in qpsolvers.available_solvers}


def resolve_all(ctl, rec, settings):
    """Every recorded QP through every path; returns {path: (times, z list)}."""
    lay = ctl.layout
    out = {}
    for label, path in (("daqp condensed, warm", DaqpPath(lay, settings)),
                        ("daqp condensed, cold", DaqpPath(lay, daqp_cold(settings))),
                        ("osqp sparse, warm", OsqpPath(lay, settings))):
        times, zs, failed = [], [], 0
        for data in rec["data"]:
            res = path.solve(data)
            times.append(res.solve_ms)
            zs.append(res.z)
            failed += not res.ok
        out[label] = (times, zs, failed)
    builder = CondensedQp(lay)
    qps = [builder.build(d) for d in rec["data"]]
    for name, solve in dense_reference_paths().items():
        times, zs, failed = [], [], 0
        for qp in qps:
            z, ms = solve(qp)
            times.append(ms)
            zs.append(z)
            failed += z is None
        out[f"{name} condensed"] = (times, zs, failed)
    return out, qps


def main() -> int:
    mpc, ctl, rec, wall = run_closed_loop()
    settings = ctl.s.solver
    print(f"scenario {ARGS.scenario}: {len(ctl.step_ms)} MPC steps, default path '{ctl.path.name}', "
          f"closed loop {wall:.1f} s wall, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print("MPC step timing (ms)")
    print(f"  linearise  {pct(rec['linearise_ms'])}")
    print(f"  build      {pct(rec['build_ms'])}")
    print(f"  solve      {pct(ctl.solve_ms)}")
    print(f"  whole step {pct(ctl.step_ms)}   (controller.step: linearise + build + solve + apply)")
    print(f"  node tick  {pct(mpc.step_times_ms)}   (with message handling)")
    it = np.asarray(ctl.iterations)
    print(f"  iterations p50 {np.percentile(it, 50):.0f}  max {it.max():.0f}; failures {ctl.counts['failures']}, "
          f"late {ctl.counts['late']}, statuses {dict((k, v) for k, v in ctl.counts.items() if k != 'solves')}")

    paths, qps = resolve_all(ctl, rec, settings)
    lay = ctl.layout
    base_label = "daqp condensed, warm" if ctl.path.name == "daqp" else "osqp sparse, warm"
    base_t, base_z, _ = paths[base_label]
    b50, b99 = np.percentile(base_t, 50), np.percentile(base_t, 99)
    print(f"\nre-solving the {len(qps)} recorded QPs ({lay.n_u + 4} variables, {qps[0].a.shape[0]} rows condensed; "
          f"sparse: {6 * lay.n_steps + lay.n_u + 4} variables)")
    print(f"  {'path':24s} {'solve ms':40s} {'x p50':>7s} {'x p99':>7s} {'max |dU|':>9s} {'max rel cost':>12s} "
          f"{'hard viol.':>10s} {'row viol.':>9s} fail")
    ok = True
    for label, (times, zs, failed) in paths.items():
        du, dc, hard, rows = 0.0, 0.0, 0.0, 0.0
        for qp, data, z, zb in zip(qps, rec["data"], zs, base_z, strict=True):
            if z is None or zb is None:
                continue
            du = max(du, float(np.abs(z[:lay.n_u] - zb[:lay.n_u]).max()))
            cb = qp.objective(zb)
            dc = max(dc, abs(qp.objective(z) - cb) / max(1.0, abs(cb)))
            hard = max(hard, max(violations(lay, data, z).values()))
            rows = max(rows, qp.max_violation(z))
        print(f"  {label:24s} {pct(times):40s} {np.percentile(times, 50) / b50:7.2f} "
              f"{np.percentile(times, 99) / b99:7.2f} {du:9.1e} {dc:12.1e} {hard:10.1e} {rows:9.1e} {failed}")
        ok &= hard <= 1e-5 and du <= 1e-2
    print("  (x p50, x p99: solve time over the default path's; |dU|, cost: against the default path's solution;\n"
          "   hard viol.: g* range and rate, P_g* range, slack sign; row viol.: every QP row;\n"
          f"   fail: no solution (OSQP: its {settings.time_limit_ms:g} ms time limit), left out of the comparison)")
    target = np.percentile(ctl.step_ms, 99)
    print(f"\ntarget p99 < 5 ms for the whole default MPC step: {target:.3f} ms -> {'met' if target < 5 else 'MISSED'}")
    print(f"every path's solutions agree (|dU| <= 1e-2) and meet the hard constraints (<= 1e-5): "
          f"{'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
