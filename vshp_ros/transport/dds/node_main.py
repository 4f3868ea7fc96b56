"""`vshp node NAME --backend dds ...`: run one node in this process (on this host or another).

    vshp node plant_simulator --backend dds --spec RUN/run.json            # as `vshp run` starts it
    vshp node plant_simulator --backend dds --params-file params.yaml \
        --scenario load-step-1pct --clock sync                           # by hand

With --spec the node reads the run spec `vshp run` wrote into the run folder
(transport/spec.py: parameters with every override applied, scenario, ticks, clock, schedule,
run id, namespace) and nothing else. By hand, it builds the same spec from one ROS 2 parameter
file (every section, `/**` included) or config/ with the scenario's overrides applied, and the
flags. Either way it builds only its own node. The node waits
until its peers are matched (--discovery-timeout), then for "GO <t0>" on stdin if
--control stdin (the launcher's way), and runs its ticks. SIGINT/SIGTERM (or "STOP", or
stdin closing) stop it cleanly; it deletes its participant on the way out.

The node belongs to one run: it takes the run id and namespace of --spec (or of a legacy
--schedule), or --run-id / --namespace (a spec built here has run id ""),
and uses inputs only from writers announcing that run id (README "Faults and isolation").
Sync timeouts are warnings; more than --max-sync-timeouts (default from the dds_transport
section of the parameter file, else config/) end the node with exit status 1.

stdout carries status lines for the launcher: `VSHP_READY`, `VSHP_PROGRESS k n`, `VSHP_DONE`,
`VSHP_WARN text` (shown on the launcher's stderr); logs go to stderr. Exit status 0: done
(or stopped on request), 1: the node failed, 2: bad input, 4: done but degraded (an input of
this node stale past its limit, or the governor in control at the end: health.py, the same
policy as `vshp run`; each reason an error line on stderr and in the report's "degraded").
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import logging
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from ...errors import InputError, RunError
from ...exitcodes import EXIT_DEGRADED, EXIT_FAILED, EXIT_OK, EXIT_USAGE
from ..timeouts import DISCOVERY_TIMEOUT_S

log = logging.getLogger("vshp_ros.node")


class UsageError(InputError):
    """Bad input to `vshp node` (exit 2)."""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vshp node", description="Run one vshp node in this process.")
    p.add_argument("name", help="node name, e.g. plant_simulator")
    p.add_argument("--backend", default="dds", help="dds (default); rclpy nodes run with `ros2 run vshp_ros NAME`")
    p.add_argument("--spec", metavar="RUN_JSON",
                   help="the run spec `vshp run` writes (RUN/run.json): parameters, scenario, ticks, clock, "
                        "schedule, run id and namespace, resolved once (then --params-file, --scenario, "
                        "--duration and --schedule are not given)")
    p.add_argument("--params-file", help="ROS 2 parameter YAML with every section (default: config/)")
    p.add_argument("--scenario", help="scenario name or .yaml path (default: steady)")
    p.add_argument("--clock", choices=("sync", "realtime"), help="sync (default) or realtime")
    p.add_argument("--rtf", type=float, help="realtime clock: real-time factor (default 1)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--schedule", help="schedule JSON (default: built from the scenario; --spec holds it)")
    p.add_argument("--report", help="write this node's measurements as JSON here on exit")
    p.add_argument("--control", choices=("none", "stdin"), default="none",
                   help="stdin: wait for 'GO <t0_epoch_s>' and obey 'STOP' (the launcher's protocol)")
    p.add_argument("--expect-recorder", action="store_true",
                   help="before tick 0, also wait for a recorder to match every output")
    p.add_argument("--discovery-timeout", type=float, default=DISCOVERY_TIMEOUT_S, metavar="S",
                   help=f"wait at most S seconds for peers before starting anyway (default {DISCOVERY_TIMEOUT_S:.0f})")
    p.add_argument("--sync-timeout", type=float, metavar="S",
                   help="sync clock: longest wait for an owed input before stepping without it "
                        "(default: dds_transport.sync_timeout_s)")
    p.add_argument("--max-sync-timeouts", type=int, metavar="N",
                   help="sync clock: fail after more than N sync timeouts (default: dds_transport.max_sync_timeouts)")
    p.add_argument("--namespace", metavar="NS",
                   help="put the topics under /NS/... instead of /vshp/... (default: the schedule's, else /vshp)")
    p.add_argument("--run-id", metavar="ID",
                   help="accept inputs only from writers of this run (default: the schedule's run id; "
                        "a schedule built here has '')")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="SCHED_FIFO priority N and mlockall for this process (exit 2 if the OS refuses; "
                        "default: the run spec's, else 0: off)")
    p.add_argument("--progress", action="store_true", help="print VSHP_PROGRESS lines (the plant always does)")
    p.add_argument("--log-level", default="INFO")
    from .netcfg import add_network_flags  # by hand on a host of a split run (docs/multi-host.md)

    add_network_flags(p)
    return p


def _status(line: str) -> None:
    """A status line for the launcher; nobody listening (it is gone) is not an error."""
    try:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()
    except (BrokenPipeError, OSError, ValueError):
        pass


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from ...config import Config, ConfigError, check_events, load_scenario, resolve
    from ...settings.base import SettingsError

    try:
        if args.params_file:
            path = Path(args.params_file)
            if not path.is_file():
                raise UsageError(f"--params-file {path}: no such file")
            scenario = load_scenario(args.scenario)
            cfg = Config.from_params_file(path)
            check_events(scenario, cfg.shared(), f"scenario {args.scenario}")
        else:
            scenario, cfg = resolve(args.scenario)
    except (ConfigError, SettingsError) as err:
        raise UsageError(str(err)) from None
    return scenario, cfg


def _transport_settings(cfg: Any) -> Any:
    """The transport settings (run.dds_transport) of the parameter file, else of config/."""
    from ...config import Config
    from ...settings.base import SettingsError
    from ...settings.transport import SECTION, DdsTransportSettings

    if cfg.has_section(SECTION):
        return cfg.node(SECTION, DdsTransportSettings)
    try:
        return Config.load().node(SECTION, DdsTransportSettings)
    except SettingsError as err:
        raise UsageError(str(err)) from None


def _spec(args: argparse.Namespace) -> Any:
    """The run spec this node runs by: --spec (the launcher's run.json, read as it is), else
    built here from --params-file or config/, --scenario, --duration, --clock and --rtf (and a
    legacy --schedule), through the same transport/spec.build_spec as `vshp run`."""
    from ..schedule import Schedule
    from ..spec import RunSpec, build_spec, check_rtf

    if args.spec:
        given = [f for f, v in (("--params-file", args.params_file), ("--scenario", args.scenario),
                                ("--duration", args.duration), ("--schedule", args.schedule)) if v is not None]
        if given:
            raise UsageError(f"--spec {args.spec}: the run spec already holds what {', '.join(given)} would give")
        spec = RunSpec.read(args.spec)
        if args.rtf is not None:
            check_rtf(args.rtf)
        return spec.with_clock(args.clock, args.rtf).with_identity(args.run_id, args.namespace)
    args.scenario = args.scenario or "steady"
    scenario, cfg = _load(args)
    spec = build_spec(args.scenario, scenario, cfg, duration_s=args.duration, clock=args.clock or "sync",
                      rtf=1.0 if args.rtf is None else args.rtf)
    if args.schedule:
        path = Path(args.schedule)
        try:
            schedule = Schedule.read(path)
        except FileNotFoundError:
            raise UsageError(f"--schedule {path}: no such file") from None
        except (OSError, UnicodeDecodeError) as err:
            raise UsageError(f"--schedule {path}: cannot be read: {err}") from None
        except (ValueError, KeyError, TypeError, IndexError) as err:
            raise UsageError(f"--schedule {path}: not a schedule written by `vshp run` "
                             f"({type(err).__name__}: {err})") from None
        spec = dataclasses.replace(spec, schedule=schedule)
    return spec.with_identity(args.run_id, args.namespace)


def _build(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """The node, the run spec and the transport settings."""
    from ...nodes.registry import ALL_NODES

    if args.name not in ALL_NODES:
        raise UsageError(f"unknown node '{args.name}'; known: {', '.join(ALL_NODES)}")
    try:
        spec = _spec(args)
        node = spec.create_node(args.name)  # the one node this process runs
        transport = _transport_settings(spec.config())
    except UsageError:
        raise
    except InputError as err:  # SettingsError, ConfigError, a bad namespace: a parameter or file, named
        raise UsageError(str(err)) from None
    if args.name not in spec.node_names:
        log.warning("%s is not part of scenario '%s' (%s); it runs on its own",
                    args.name, spec.scenario_name, ", ".join(spec.node_names))
    return node, spec, transport


def _control_thread(runner: Any, go: threading.Event, t0: list[float]) -> None:
    for line in sys.stdin:
        word, _, rest = line.strip().partition(" ")
        if word == "GO":
            t0[0] = float(rest) if rest else time.time()
            go.set()
        elif word == "STOP":
            break
    runner.request_stop()  # STOP or stdin closed (the launcher is gone)
    go.set()


def run_dds(args: argparse.Namespace) -> int:
    from .clocks import run_realtime, run_sync
    from .env import check_cyclonedds_uri
    from .netcfg import apply_network_flags
    from .participant import domain_id_from_env
    from .runner import NodeRunner, SyncTimeoutsExceeded

    apply_network_flags(args)
    # a node the launcher starts (--control stdin) runs with the URI the launcher checked
    check_cyclonedds_uri(ask_cyclone=args.control != "stdin")
    try:
        domain_id_from_env()
    except ValueError as err:
        raise UsageError(str(err)) from None
    if args.report:  # a report that cannot be written is bad input now, not an error after the run
        from ...writable import check_writable_file

        check_writable_file(Path(args.report), "--report")
    node, spec, transport = _build(args)
    from ..realtime import GcPolicy, apply_rt_priority

    apply_rt_priority(spec.rt_priority if args.rt_priority is None else args.rt_priority)  # before DDS threads
    schedule, n_ticks, clock = spec.schedule, spec.n_ticks, spec.clock
    sync_timeout = args.sync_timeout if args.sync_timeout is not None else transport.sync_timeout_s
    if not sync_timeout > 0:
        raise UsageError(f"--sync-timeout must be positive, got {sync_timeout}")
    max_timeouts = args.max_sync_timeouts if args.max_sync_timeouts is not None else transport.max_sync_timeouts
    runner = NodeRunner(node, schedule, clock, expect_recorder=args.expect_recorder,
                        sync_timeout_s=sync_timeout, max_sync_timeouts=max_timeouts)
    runner.on_warning = lambda text: _status("VSHP_WARN " + text)
    runner.common_start = args.control == "stdin"  # the launcher's GO gives every node one t0
    if clock == "realtime":
        runner.gc = GcPolicy(transport.realtime_gc)
    report: dict[str, Any] = {}
    status = EXIT_OK

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("%s: signal %d, stopping", node.name, signum)
        runner.request_stop()
        go.set()

    go = threading.Event()
    t0 = [0.0]
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        runner.setup()
        if runner.gc is not None:  # realtime: start-up objects frozen, collections only between steps
            runner.gc.start()
        else:
            gc.freeze()  # start-up objects (numpy, scipy, rosbags) out of the collector's way: no long pauses
        short = runner.wait_discovery(args.discovery_timeout)
        if short:
            log.warning("%s: starting without all peers after %.0f s: %s", node.name,
                        args.discovery_timeout, "; ".join(short))
        _status("VSHP_READY " + json.dumps({"node": node.name, "unmatched": short}))
        if args.control == "stdin":
            threading.Thread(target=_control_thread, args=(runner, go, t0), daemon=True).start()
            while not go.wait(0.2):
                pass
        elif clock == "realtime":  # by hand: the run's common start from its plant (start.py)
            from .start import hand_start

            t0[0], runner.common_start = hand_start(runner, args.discovery_timeout)
        else:
            t0[0] = time.time()
        if not runner.stopping:
            every = max(1, n_ticks // 100)

            def progress(k: int) -> None:
                if k % every == 0 or k == n_ticks:
                    _status(f"VSHP_PROGRESS {k} {n_ticks}")

            if node.name == "plant_simulator" or args.progress:
                runner.on_step = progress
            start = time.perf_counter()
            if clock == "sync":
                runner.completed = run_sync(runner, n_ticks)
            else:
                runner.completed = run_realtime(runner, n_ticks, t0[0], spec.rtf)
            report["wall_s"] = time.perf_counter() - start
            runner.publish_diagnostics()  # the final array, stamped at its last tick: every bag holds it
            runner.flush()
    except SyncTimeoutsExceeded as err:  # an expected failure: said plainly, no traceback
        log.error("%s failed: %s", node.name, err)
        report["error"] = str(err)
        status = EXIT_FAILED
    except RunError as err:  # a stated failure (e.g. a non-finite plant state): the message says it all
        log.error("%s failed: %s", node.name, err)
        report["error"] = f"{type(err).__name__}: {err}"
        status = EXIT_FAILED
    except Exception as err:  # a failing node says what failed; the launcher shows this log
        log.error("%s failed: %s\n%s", node.name, err, traceback.format_exc())
        report["error"] = f"{type(err).__name__}: {err}"
        status = EXIT_FAILED
    finally:
        report.update(runner.report())
        report["n_ticks"] = n_ticks
        health = _health(node, report) if status == EXIT_OK and runner.completed else EXIT_OK
        runner.close()
        if args.report:
            from ...results import json_safe  # valid JSON: a non-finite number is null

            Path(args.report).write_text(json.dumps(json_safe(report), indent=1, default=float, allow_nan=False))
    if status == EXIT_OK:
        _status("VSHP_DONE " + json.dumps({"node": node.name, "completed": runner.completed}))
        status = health
    return status


def _health(node: Any, report: dict[str, Any]) -> int:
    """The exit-code policy of a launched run (vshp_ros/health.py) for this one node: an input
    stale past its limit, or the governor in control at the end, is an error on stderr, in
    the report ("degraded") and exit 4 (EXIT_DEGRADED), as `vshp run` would give."""
    from ...health import degraded

    deg = degraded({"nodes": {node.name: report.get("diagnostics", {})}}, [node])
    if not deg["degraded"]:
        return EXIT_OK
    for line in deg["reasons"]:
        log.error("%s", line)
    report["degraded"] = deg
    return EXIT_DEGRADED


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format=f"[%(levelname)s] {args.name}: %(message)s", stream=sys.stderr,
                        force=True)
    try:
        if args.backend != "dds":
            raise UsageError(f"--backend {args.backend}: this is the dds node program; `vshp node` chooses "
                             "the backend's (transport/backend.node_main)")
        # (started by the launcher, the node already dies with it: supervisor.py sets
        # PR_SET_PDEATHSIG for every child, and stdin closing stops it too)
        return run_dds(args)
    except InputError as err:
        print(f"vshp node: error: {err}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
