"""Benchmark of the MPC step (a benchmark, not a test).

    python bench/mpc.py [--scenario load-step-1pct] [--solver daqp|osqp]

1. Runs the scenario in-process (every node, lockstep) and times each MPC step: linearise
   (stationary point, Jacobians, discretisation), build (the QP matrices) and solve; prints
   p50/p99/max, iterations and failures.
2. Re-solves the recorded QPs through DAQP (condensed, warm and cold), OSQP (sparse, set up once
   and updated, warm-started), quadprog and PIQP (condensed, through qpsolvers), checks that the
   solutions agree with the default path's and meet every hard constraint, and prints each
   path's solve time as a ratio to the default's.
3. Replays the recorded MPC inputs through fresh controllers (--replays times, default 5) and
   prints the whole step's per-step minimum over the replays: the same 601 QPs, with most of the
   time other processes took on a shared machine filtered out (an estimate of the idle figure).
4. Discretisation: scipy.linalg.expm (the package's control.discretise.zoh) against the
   hand-written Taylor series with scaling and squaring the MPC used before, per call on the
   recorded step matrices and for the whole step (the closed loop run again with the Taylor
   discretiser swapped in).

OPENBLAS_NUM_THREADS is set to 1 here, before numpy and scipy load their OpenBLAS, unless the
environment sets it (multithreaded OpenBLAS makes small scipy.linalg calls cost milliseconds on
2-core machines; importing vshp_ros sets it too, but scipy.linalg is imported first here); the
figure is printed with the results.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy and scipy: see the docstring

import argparse
import copy
import dataclasses
import math
import sys
import time

import numpy as np
from scipy.linalg import expm

from vshp_ros.config import resolve
from vshp_ros.control.mpc.condensed import CondensedQp
from vshp_ros.control.mpc.controller import MpcController
from vshp_ros.control.mpc.qp import violations
from vshp_ros.control.mpc.solvers import DaqpPath, OsqpPath
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.inproc import LockstepRuntime

PARSER = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
PARSER.add_argument("--scenario", default="load-step-1pct")
PARSER.add_argument("--solver", choices=("daqp", "osqp"), default=None, help="override solver.name")
PARSER.add_argument("--replays", type=int, default=5, help="replays of the recorded inputs (0: none)")
ARGS = PARSER.parse_args() if __name__ == "__main__" else PARSER.parse_args([])


def pct(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"p50 {np.percentile(v, 50):7.3f}  p99 {np.percentile(v, 99):7.3f}  max {v.max():7.3f}"


TAYLOR_ORDER = 14


def expm_taylor(m: np.ndarray) -> np.ndarray:
    """The MPC's former matrix exponential, kept here for the comparison: scaling and squaring
    with a Taylor series (‖m/2^s‖₁ ≤ 1/2, order 14), numpy only."""
    norm = float(np.abs(m).sum(axis=0).max())
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    a = m / 2.0**s
    term = np.eye(m.shape[0])
    out = term.copy()
    for k in range(1, TAYLOR_ORDER + 1):
        term = term @ a / k
        out += term
    for _ in range(s):
        out = out @ out
    return out


def augmented(a, b, c, dt):
    nx, nu = b.shape
    m = np.zeros((nx + nu + 1, nx + nu + 1))
    m[:nx, :nx], m[:nx, nx:nx + nu], m[:nx, -1] = a, b, c
    return m * dt


def zoh_taylor(a, b, c, dt):
    """Zero-order hold through `expm_taylor` (the former control/mpc/discretise.zoh)."""
    nx, nu = b.shape
    e = expm_taylor(augmented(a, b, c, dt))
    return e[:nx, :nx], e[:nx, nx:nx + nu], e[:nx, -1]


def run_closed_loop(discretise=None):
    overrides = {"mpc_controller.solver.name": ARGS.solver} if ARGS.solver else {}
    scenario, cfg = resolve(ARGS.scenario, overrides)
    nodes = create_nodes(cfg, scenario)
    mpc = next(n for n in nodes if n.name == "mpc_controller")
    ctl = mpc.controller
    if discretise is not None:
        ctl.discretise = discretise
    rec = {"linearise_ms": [], "build_ms": [], "data": [], "results": [], "continuous": [], "inputs": [],
           "discretiser": ctl.discretise}
    linearise, solve, disc, step = ctl.linearise, ctl.path.solve, ctl.discretise, ctl.step

    def recorded_discretise(a, b, c, dt):
        rec["continuous"].append((a.copy(), b.copy(), c.copy(), dt))
        return disc(a, b, c, dt)

    def timed_linearise(inp, omega_ref):
        t0 = time.perf_counter()
        data = linearise(inp, omega_ref)
        rec["linearise_ms"].append((time.perf_counter() - t0) * 1e3)
        return data

    def recorded_step(inp):  # the copy is made after controller.step has taken its time
        out = step(inp)
        rec["data"].append(copy.deepcopy(ctl.last_data))
        rec["inputs"].append(inp)
        return out

    def recorded_solve(data):
        res = solve(data)
        rec["build_ms"].append(res.build_ms)
        rec["results"].append(res)
        return res

    ctl.linearise, ctl.path.solve, ctl.discretise = timed_linearise, recorded_solve, recorded_discretise
    ctl.step = recorded_step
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


def replay(ctl, rec, repeats: int) -> np.ndarray:
    """Whole-step times (ms) of the recorded inputs through `repeats` fresh controllers, the
    minimum per step."""
    runs = []
    for _ in range(repeats):
        fresh = MpcController(ctl.shared, ctl.s)
        for inp in rec["inputs"]:
            fresh.step(inp)
        runs.append(np.asarray(fresh.step_ms))
    return np.min(runs, axis=0)


def compare_discretisations(ctl, rec) -> None:
    """scipy expm against the Taylor series: per call on the recorded matrices, and the whole
    step of a second closed-loop run with the Taylor discretiser."""
    mats = [augmented(*args) for args in rec["continuous"]]
    per_call = {}
    for label, fun in (("scipy.linalg.expm", expm), ("Taylor (numpy)", expm_taylor)):
        times = []
        for m in mats:
            t0 = time.perf_counter()
            fun(m)
            times.append((time.perf_counter() - t0) * 1e3)
        per_call[label] = times
    diff = max(float(np.abs(expm(m) - expm_taylor(m)).max()) for m in mats)
    _, ctl_t, _, _ = run_closed_loop(discretise=zoh_taylor)
    print(f"\ndiscretisation of the {len(mats)} recorded {mats[0].shape[0]}x{mats[0].shape[0]} augmented "
          f"matrices (ms): max |expm - Taylor| {diff:.1e}")
    for label, times in per_call.items():
        print(f"  {label:38s} per call   {pct(times)}")
    disc = rec["discretiser"]
    print(f"  {'configured (' + disc.__module__ + '.' + disc.__name__ + ')':38s} whole step "
          f"{pct(ctl.step_ms)}   (the run above)")
    print(f"  {'Taylor (numpy)':38s} whole step {pct(ctl_t.step_ms)}   (second closed-loop run)")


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
    compare_discretisations(ctl, rec)
    target = np.percentile(ctl.step_ms, 99)
    load = os.getloadavg()
    print(f"\nwhole default MPC step p99 {target:.3f} ms: target < 5 ms {'met' if target < 5 else 'MISSED'}; "
          f"<= 1 ms (idle machine) {'met' if target <= 1 else 'missed'}; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if ARGS.replays > 0:
        best = replay(ctl, rec, ARGS.replays)
        print(f"whole step, per-step minimum of {ARGS.replays} replays: {pct(best)}  "
              f"-> p99 <= 1 ms {'met' if np.percentile(best, 99) <= 1 else 'missed'}")
    applied = max((max(violations(lay, d, r.z).values()) for d, r in zip(rec["data"], rec["results"], strict=True)
                   if r.ok), default=0.0)
    print(f"default path, every step: largest hard-constraint violation {applied:.1e}")
    print(f"every path's solutions agree (|dU| <= 1e-2) and meet the hard constraints (<= 1e-5): "
          f"{'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
