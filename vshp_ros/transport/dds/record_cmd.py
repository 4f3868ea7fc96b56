"""`vshp record`: the recorder of a run as a command, for a run whose nodes were started by
hand or on several hosts (README "Nodes on separate machines").

    vshp record --out BAG --spec RUN/run.json                     # a run `vshp run` planned
    vshp record --out BAG --scenario load-step-1pct --clock realtime [--duration S]   # by hand

The run is described as `vshp node` describes it (the same flags, the same spec: node_main._spec),
so the recorder subscribes to exactly the run's topics, under its namespace, and records only
its run id's writers. It records until SIGINT/SIGTERM (or --control stdin's STOP), then closes
the bag; `vshp results BAG --out DIR` turns the bag into timeseries.csv, metrics.json and plots.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from ...errors import InputError
from ...exitcodes import EXIT_USAGE


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vshp record", description="Record a run's topics into a rosbag2 bag.")
    p.add_argument("--out", required=True, help="bag folder to create (must not exist)")
    p.add_argument("--spec", metavar="RUN_JSON", help="the run spec `vshp run` wrote (RUN/run.json)")
    p.add_argument("--params-file", help="ROS 2 parameter YAML with every section (default: config/)")
    p.add_argument("--scenario", help="scenario name or .yaml path (default: steady)")
    p.add_argument("--clock", choices=("sync", "realtime"), help="the run's clock (default: the spec's, else sync)")
    p.add_argument("--rtf", type=float, help="realtime clock: real-time factor (default 1)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--namespace", metavar="NS", help="the run's namespace (default: the spec's, else /vshp)")
    p.add_argument("--run-id", metavar="ID", help="record only writers of this run (default: the spec's, else any)")
    p.add_argument("--report", help="write per-topic counts as JSON here on exit")
    p.add_argument("--control", choices=("none", "stdin"), default="none",
                   help="stdin: stop on 'STOP' or when stdin closes")
    p.add_argument("--discovery-timeout", type=float, default=30.0, metavar="S",
                   help="wait at most S seconds for the run's producers (default 30)")
    p.add_argument("--flush-s", type=float, default=0.5, help="flush the bag at least this often (default 0.5 s)")
    from .netcfg import add_network_flags

    add_network_flags(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from .env import check_cyclonedds_uri
    from .node_main import _spec
    from .recorder import main as recorder_main

    args = parser().parse_args(argv)
    args.schedule = None
    try:
        out = Path(args.out)
        if out.exists():
            raise InputError(f"--out {out}: already exists (a bag is written into a new folder)")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"--out {out}: cannot create {out.parent}: {err.strerror}") from None
        from .netcfg import apply_network_flags

        apply_network_flags(args)
        check_cyclonedds_uri(ask_cyclone=True)
        spec = _spec(args)
    except InputError as err:
        print(f"vshp record: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    with tempfile.TemporaryDirectory(prefix="vshp-record-") as tmp:
        spec_path = spec.write(Path(tmp) / "run.json")
        cmd = ["--out", str(out), "--spec", str(spec_path), "--control", args.control,
               "--discovery-timeout", repr(args.discovery_timeout), "--flush-s", repr(args.flush_s)]
        if args.report:
            cmd += ["--report", args.report]
        return recorder_main(cmd)


if __name__ == "__main__":
    sys.exit(main())
