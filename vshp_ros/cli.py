"""`vshp`: run scenarios, list them, run single nodes, inspect bags."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from .config import check_key, list_scenarios, load_scenario, parse_value, quote
from .errors import InputError, RunError
from .exitcodes import EXIT_DEGRADED, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from .progress import ProgressBar
from .settings.base import SettingsError
from .settings.scenario import MAX_DURATION_S
from .transport.backend import BACKENDS
from .writable import check_out_path


def _overrides(pairs: list[str]) -> dict[str, Any]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SettingsError(quote(pair), "--set takes KEY=VALUE, e.g. --set vsg.droop=0.04")
        key = key.strip()
        check_key(key)
        out[key] = parse_value(value, key)
    return out


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"{name:24s} {sc.controller:4s} {sc.duration_s:6.0f} s  {sc.description}")
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from .orchestrator import RunRequest, execute, plan

    # SIGTERM during the run: as Ctrl-C (orchestrator.execute installs that, once)

    if args.scenario == "paper":
        from .paper import run_paper

        out = Path(args.out or "runs/paper")
        check_out_path(out)
        run_paper(out, backend=args.backend, clock=args.clock, overrides=_overrides(args.set),
                  overwrite=args.overwrite, quiet=args.quiet, duration_s=args.duration, realtime_factor=args.rtf)
        print(f"paper figures and runs written to {out}/")
        return EXIT_OK
    out = Path(args.out or f"runs/{args.scenario}")
    check_out_path(out)  # names that fit the file system, a lock that can be a file
    request = RunRequest(scenario=args.scenario, out=out, backend=args.backend, clock=args.clock,
                         overrides=_overrides(args.set), duration_s=args.duration, overwrite=args.overwrite,
                         plots=not args.no_plots, realtime_factor=args.rtf, namespace=args.namespace,
                         secure=args.secure, keystore=Path(args.keystore) if args.keystore else None,
                         rt_priority=args.rt_priority,
                         nodes=_split_nodes(args))
    planned = plan(request)  # every input checked; nothing written yet
    with ProgressBar(f"{args.scenario} ({args.backend})") if not args.quiet else _NoProgress() as progress:
        result = execute(planned, progress if not args.quiet else None)
    p = result.metrics["paper"]
    print(f"{args.scenario}: {result.metrics['duration_s']:.1f} s simulated in {result.wall_s:.2f} s; "
          f"peak |Δf| {p['peak_abs_delta_f_pct']:.3f} %, ΔP_g(2 s) {p['p_g_change_at_2s']:+.3f} pu, "
          f"h_st max {p['h_st_max']:.4f}, ω [{p['omega_min']:.4f}, {p['omega_max']:.4f}]")
    print(f"outputs in {out}/ (timeseries.csv, metrics.json, plots/)")
    return _health(result.metrics)


def _split_nodes(args: argparse.Namespace) -> tuple[str, ...] | None:
    """--nodes (a run split over hosts) and --interface/--peer (this host's Cyclone config), checked."""
    from .transport.dds.netcfg import apply_network_flags

    apply_network_flags(args)
    return tuple(n.strip() for n in args.nodes.split(",")) if args.nodes is not None else None


def _health(metrics: dict[str, Any]) -> int:
    """Transfers and degradation on stderr; EXIT_DEGRADED for a degraded run (health.py)."""
    from .health import transfer_notes

    for line in transfer_notes(metrics):
        print(f"vshp: warning: {line}", file=sys.stderr)
    deg = metrics.get("degraded") or {}
    for line in deg.get("reasons", []):
        print(f"vshp: error: {line}", file=sys.stderr)
    if deg.get("degraded"):
        print("vshp: the run was degraded (exit 4); see metrics.json \"degraded\"", file=sys.stderr)
        return EXIT_DEGRADED
    return EXIT_OK


class _NoProgress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *_exc: Any) -> None:
        pass


def cmd_node(args: argparse.Namespace) -> int:
    from .transport.backend import node_main

    return node_main(args.rest)


def cmd_bag_info(args: argparse.Namespace) -> int:
    from .bag import BagError, info, recover

    try:
        if args.recover:
            print(recover(Path(args.bag)))
        text = info(Path(args.bag))
    except BagError as err:  # not a readable bag: the path is the user's input
        raise InputError(str(err)) from None
    print(text)
    return EXIT_OK


def cmd_results(args: argparse.Namespace) -> int:
    from .bag_results import results_from_bag

    out = Path(args.out)
    metrics = results_from_bag(Path(args.bag), out, scenario=args.scenario, overrides=_overrides(args.set),
                               namespace=args.namespace, plots=not args.no_plots, overwrite=args.overwrite)
    late = sum(metrics.get("late_messages", {}).values())
    print(f"{args.bag}: {metrics['duration_s']:.2f} s, {metrics['ticks']} ticks "
          f"(parameters from {metrics['parameters_from']})" + (f"; {late} late messages left out" if late else ""))
    if metrics.get("diagnostics"):
        from .transport.diagnostics import summary_lines

        print("/diagnostics:\n" + "\n".join("  " + line for line in summary_lines(metrics["diagnostics"])))
    print(f"outputs in {out}/ (timeseries.csv, metrics.json{'' if args.no_plots else ', plots/'})")
    return EXIT_OK


def cmd_params(args: argparse.Namespace) -> int:
    from .paramdoc import parameter_table

    print(parameter_table(args.node))
    return EXIT_OK


def cmd_security(args: argparse.Namespace) -> int:
    from .config import resolve
    from .transport.rclpy_adapter.security import policy_xml
    from .transport.spec import build_spec

    spec = build_spec(args.scenario, *resolve(args.scenario, {}), namespace=args.namespace)
    print(policy_xml(spec.schedule), end="")
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vshp", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenarios", help="list the scenarios in config/scenarios/")
    s.set_defaults(func=cmd_scenarios)

    r = sub.add_parser("run", help="run a scenario (or 'paper' for all of the paper's cases and figures)")
    r.add_argument("scenario", help="scenario name (see `vshp scenarios`), a scenario .yaml path, or 'paper'")
    r.add_argument("--backend", default="inproc", choices=tuple(BACKENDS),
                   help="inproc: one process, lockstep; dds: every node its own process over Cyclone DDS")
    r.add_argument("--clock", default="sync", choices=("sync", "realtime"),
                   help="dds/rclpy: sync = plant is time master (lockstep numbers); realtime = wall clock")
    r.add_argument("--rtf", type=float, default=1.0, help="realtime clock: real-time factor (default 1)")
    r.add_argument("--out", help="output folder (default runs/SCENARIO)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter, e.g. --set vsg.droop=0.04 (repeatable)")
    r.add_argument("--duration", type=float, metavar="SECONDS",
                   help=f"simulated time (default: the scenario's; at most {MAX_DURATION_S:.0e} s)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    r.add_argument("--namespace", metavar="NS",
                   help="dds: put the run's topics under /NS/... instead of /vshp/... (README 'Faults and isolation')")
    r.add_argument("--secure", action="store_true",
                   help="rclpy: SROS2 (DDS Security), one enclave per process, least-privilege permissions "
                        "from the nodes' ports, Enforce (README 'Security')")
    r.add_argument("--keystore", metavar="DIR",
                   help="with --secure: the SROS2 keystore, created if missing (default: one per user and "
                        "ROS_DOMAIN_ID under ~/.local/share/vshp_ros/)")
    r.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="dds/rclpy: every node process at SCHED_FIFO priority N with mlockall "
                        "(exit 2 if the OS refuses; default 0: off)")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.add_argument("--nodes", metavar="N,...",
                   help="dds: run only these nodes (and the recorder) on this host, the owner of the run; the "
                        "others run on hosts that `vshp join` (README 'Nodes on separate machines')")
    from .transport.dds.netcfg import add_network_flags

    add_network_flags(r)
    r.set_defaults(func=cmd_run)

    j = sub.add_parser("join", help="run this host's nodes of a run another host owns (`vshp run ... --nodes`)",
                       add_help=False)
    j.add_argument("rest", nargs=argparse.REMAINDER)

    n = sub.add_parser("node", help="run one node (e.g. on another host): vshp node NAME --backend dds ...",
                       add_help=False)
    n.add_argument("rest", nargs=argparse.REMAINDER)
    n.set_defaults(func=cmd_node)

    rec = sub.add_parser("record", help="record a run's topics into a bag (nodes started by hand or on other "
                         "hosts): vshp record --out BAG --spec RUN/run.json | --scenario S ...", add_help=False)
    rec.add_argument("rest", nargs=argparse.REMAINDER)

    b = sub.add_parser("bag-info", help="summarise a rosbag2 bag without ROS")
    b.add_argument("bag", help="bag folder, e.g. runs/load-step-1pct/bag")
    b.add_argument("--recover", action="store_true",
                   help="first rebuild a bag whose recording was not closed (no metadata.yaml: the recorder "
                        "was killed); the original is kept as BAG.unclosed/")
    b.set_defaults(func=cmd_bag_info)

    rs = sub.add_parser("results", help="timeseries.csv, metrics.json and plots from any bag of a run "
                        "(also one `ros2 bag record` made), streamed")
    rs.add_argument("bag", help="bag folder, e.g. runs/load-step-1pct/bag")
    rs.add_argument("--out", required=True, help="folder to write the results into")
    rs.add_argument("--scenario", help="the run's scenario, for its hard limits (default: as the bag or its run "
                    "folder names it)")
    rs.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a parameter the run had, for its hard limits (repeatable)")
    rs.add_argument("--namespace", metavar="NS", help="the run's namespace (default: from the bag)")
    rs.add_argument("--overwrite", action="store_true", help="replace results already in --out")
    rs.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    rs.set_defaults(func=cmd_results)

    se = sub.add_parser("security", help="SROS2: print the permission policy of a run (`vshp security policy`)")
    se_sub = se.add_subparsers(dest="security_command", required=True)
    sp = se_sub.add_parser("policy", help="print the least-privilege SROS2 policy generated from the nodes' ports")
    sp.add_argument("scenario", nargs="?", default="load-step-1pct",
                    help="the scenario whose nodes get enclaves (default load-step-1pct)")
    sp.add_argument("--namespace", metavar="NS", help="the run's namespace (default /vshp)")
    sp.set_defaults(func=cmd_security)

    pa = sub.add_parser("params", help="list every parameter with unit, source and meaning")
    pa.add_argument("node", nargs="?", help="only this node's section")
    pa.set_defaults(func=cmd_params)

    from .studies import add_study_parser

    add_study_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # A job a non-interactive shell starts with `&` inherits SIGINT as ignored, and Python then
    # installs no handler: `kill -INT` would do nothing. An operator's interrupt must stop a run.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if argv[:1] == ["node"]:  # everything after `node` belongs to the node's own parser
        from .transport.backend import node_main

        return node_main(argv[1:])
    if argv[:1] == ["join"]:  # its own parser (transport/dds/join.py)
        from .transport.dds.join import main as join_main

        return join_main(argv[1:])
    if argv[:1] == ["record"]:  # the recorder's own parser (transport/dds/record_cmd.py)
        from .transport.dds.record_cmd import main as record_main

        return record_main(argv[1:])
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="[%(levelname)s] %(name)s: %(message)s")
    try:
        return args.func(args)
    except InputError as err:  # bad input only: a flag, key, file or variable, named
        print(f"vshp: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except RunError as err:  # the run failed for a stated reason (not a bug): no traceback
        print(f"vshp: run failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt as err:
        print(f"vshp: {err or 'interrupted'}", file=sys.stderr)
        return EXIT_INTERRUPTED
    # any other exception is a bug: Python prints its traceback and exits 1 (EXIT_FAILED)


if __name__ == "__main__":
    sys.exit(main())
