"""The value of the local governor, shown (issue 14 item 9): the unit-loss case with the MPC
stopped (a hung or killed process) at t = 1 s, in-process and lockstep, in three ways:

- hold-last: the governor only passes the MPC through (`pid_governor.fallback.enabled: false`),
  so when the MPC stops the last setpoint is held, as before issue 14;
- governor fallback: the local PI governor takes control after the configured timeout;
- fallback with restart: as the realtime launchers do (transport/restart.py), a fresh MPC
  starts `--restart-after` seconds after the kill (dds_transport.restart.delay_s plus the
  start-up of a node process, measured: README "When a part fails") and takes control back
  after its healthy time.

For each: ω min, the h_st extremes and the time in fallback; the panels with the fallback marked.

    python -m vshp_ros.defense_study [--out docs/figures] [--scenario gen-trip-mpc] [--stop-at 1.0]
        [--restart-after 4.0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .config import resolve
from .errors import RunError
from .nodes.faults import restart_node, stop_node
from .nodes.registry import create_nodes
from .results import ResultStream, Timeseries
from .transport.inproc import LockstepRuntime

WAYS = {"hold-last": {"pid_governor.fallback.enabled": False}, "governor fallback": {},
        "fallback with restart": {}}
RESTARTED = "fallback with restart"
#: seconds from the MPC's death to its restart: delay_s 1 s + a node process's start-up (imports,
#: discovery) of about 3 s on this 2-core machine (README "When a part fails")
RESTART_AFTER_S = 4.0


def run_stopped(scenario: str, overrides: dict[str, Any], stop_at_s: float | None,
                duration_s: float | None = None, node: str = "mpc_controller",
                restart_after_s: float | None = None) -> tuple[Timeseries, dict[str, Any]]:
    """One lockstep run with `node` stopped at stop_at_s (None: nothing fails), restarted
    `restart_after_s` later if given: its table and a summary (ω min, h_st extremes, time in
    fallback, transfers, the governor's diagnostics)."""
    from .results import Recorder

    sc, cfg = resolve(scenario, overrides)
    nodes = create_nodes(cfg, sc)
    if stop_at_s is not None and restart_after_s is not None:
        def fresh() -> Any:
            return next(n for n in create_nodes(cfg, sc) if n.name == node)

        nodes = restart_node(nodes, node, stop_at_s, stop_at_s + restart_after_s, fresh)
    elif stop_at_s is not None:
        nodes = stop_node(nodes, node, stop_at_s)
    tick = nodes[0].tick_s
    rec = Recorder()
    stream = ResultStream({"p_g_min": 0.0, "p_g_max": 1.0, "g_ref_min": 0.1, "g_ref_max": 1.3,
                           "g_ref_rate_max_per_s": 0.2, "setpoint_period_s": 0.2, "servo_rate_window_s": 0.2,
                           "servo_rate_max_per_s": 0.2}, {p.topic for n in nodes for p in n.outputs})

    def both(topic: str, msg: Any) -> None:
        rec(topic, msg)
        stream(topic, msg)

    n_ticks = int(round((duration_s or sc.duration_s) / tick))
    stopped_by: str | None = None
    try:
        LockstepRuntime(nodes, tick, both).run(n_ticks)
    except RunError as err:  # a protection trip (or a non-physical state) ends the run: say so
        stopped_by = str(err)
    metrics = stream.metrics()
    ts = Timeseries.from_recorder(rec)
    gov = next((n for n in nodes if n.name == "pid_governor"), None)
    fb = gov.diagnostics().get("fallback", {}) if gov is not None else {}
    ex = metrics["extremes"]
    summary = {"omega_min": ex["omega"]["min"], "t_omega_min_s": ex["omega"].get("t_min"),
               "h_st_min": ex["h_st"]["min"], "h_st_max": ex["h_st"]["max"],
               "time_in_fallback_s": fb.get("time_in_fallback_s", 0.0), "transfers": fb.get("events", []),
               "in_control_at_end": fb.get("in_control_at_end"), "violations": metrics["violations"],
               "t_end_s": metrics["duration_s"], "stopped_by": stopped_by}
    return ts, summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vshp_ros.defense_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("docs/figures"))
    p.add_argument("--scenario", default="gen-trip-mpc")
    p.add_argument("--stop-at", type=float, default=1.0, help="time the MPC stops (s)")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--restart-after", type=float, default=RESTART_AFTER_S,
                   help=f"fallback with restart: seconds from the stop to the restart (default {RESTART_AFTER_S:g})")
    args = p.parse_args(argv)
    from .plots import plot_panels

    runs: dict[str, Timeseries] = {}
    table: dict[str, Any] = {}
    for way, overrides in {"MPC healthy": {}, **WAYS}.items():
        stop = None if way == "MPC healthy" else args.stop_at
        ts, summary = run_stopped(args.scenario, overrides, stop, args.duration,
                                  restart_after_s=args.restart_after if way == RESTARTED else None)
        runs[way], table[way] = ts, summary
        print(f"{way:18s} omega min {summary['omega_min']:.4f}  h_st [{summary['h_st_min']:.4f}, "
              f"{summary['h_st_max']:.4f}]  time in fallback {summary['time_in_fallback_s']:.2f} s  "
              f"transfers {[(round(e['t'], 3), e['to'], e['reason']) for e in summary['transfers']]}"
              + (f"\n{'':18s} {summary['stopped_by']}" if summary["stopped_by"] else ""))
    args.out.mkdir(parents=True, exist_ok=True)
    note = "\n".join(f"{w}: ω min {s['omega_min']:.3f}, h_st [{s['h_st_min']:.3f}, {s['h_st_max']:.3f}], "
                      f"fallback {s['time_in_fallback_s']:.1f} s"
                      + (f"; TRIPPED ({s['stopped_by'].split(';')[0]})" if s["stopped_by"] else "")
                      for w, s in table.items())
    fig = plot_panels(runs, args.out / "fallback_unit_loss.png",
                      f"{args.scenario}, MPC stopped at t = {args.stop_at:g} s (shaded: governor in control)", note)
    (args.out / "fallback_unit_loss.json").write_text(json.dumps(
        {"scenario": args.scenario, "stop_at_s": args.stop_at, "restart_after_s": args.restart_after,
         "runs": table}, indent=1, default=float))
    print(f"wrote {fig} and {args.out / 'fallback_unit_loss.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
