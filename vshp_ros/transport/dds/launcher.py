"""The distributed run (`vshp run SCENARIO --backend dds`): every node of the scenario its own
OS process, started with the single-node command `python -m vshp_ros.cli node NAME --backend
dds --spec RUN/run.json ...`, plus a recorder process that writes the bag.

Sequence: the run spec run.json is in the run folder (the orchestrator wrote it; every process
reads only that; params.yaml and schedule.json beside it are copies for operators); start the recorder and
the nodes (logs in logs/NAME.log); wait until every process reports its peers matched
(VSHP_READY); send "GO <t0>" to every node; follow the plant's progress; wait for every node
to finish its ticks; stop the recorder (it drains its readers and closes the bag); gather the
nodes' reports into the metrics. A node that exits early fails the run with its name and the
tail of its log; in a realtime run an estimator or controller that died is restarted instead
(transport/restart.py, dds_transport.restart). The processes run under
transport/supervisor.py: SIGINT or SIGTERM to this process stops every child (STOP, then
SIGTERM, then SIGKILL), closes the bag and leaves no
orphan; children also die with this process (PR_SET_PDEATHSIG, and stdin closing).

Nothing is lost: on any failure or interrupt the run folder stays (`DIR.partial/`) with the
closed bag, the logs and failure.json (what happened, when, which process); the error names
the folder. A run fails loudly, after the bag is closed, if the recorder lost a message of a
sync run, if there were more sync timeouts than dds_transport.max_sync_timeouts, or if inputs
came from outside the run and dds_transport.foreign_inputs is "fail". Every run has its own
run id (run.json): its nodes and recorder accept only each other's writers, so runs on
one domain and namespace never mix (README "Faults and isolation").

This module itself loads no DDS library: it only starts and watches processes.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...exitcodes import EXIT_DEGRADED, EXIT_OK
from ...stats import summary
from ..restart import Restarter
from ..schedule import Schedule
from ..supervisor import STOP_LINE, ChildProcess, Exit, LaunchError, Supervisor, Terminated, child_env
from ..timeouts import (
    REALTIME_START_DELAY_S,
    RECORDER_CLOSE_TIMEOUT_S,
    SIGKILL_TIMEOUT_S,
    SIGTERM_TIMEOUT_S,
    run_limit_s,
)
from .split import note_link_losses, progress_source, split_plan, with_remote_nodes

#: a node's VSHP_WARN lines shown on this process's stderr (the rest: a pointer to its log)
WARNINGS_SHOWN = 20


def warn(text: str) -> None:
    """A warning for the operator, on this process's stderr."""
    with contextlib.suppress(OSError, ValueError):
        sys.stderr.write(f"vshp: warning: {text}\n")
        sys.stderr.flush()


def _warnings_of(name: str, log_path: Path) -> Callable[[str], None]:
    """A ChildProcess on_status that shows the child's first VSHP_WARN lines on stderr."""
    count = 0

    def on_status(line: str) -> None:
        nonlocal count
        if not line.startswith("VSHP_WARN"):
            return
        count += 1
        if count <= WARNINGS_SHOWN:
            warn(line[len("VSHP_WARN"):].strip())
        elif count == WARNINGS_SHOWN + 1:
            warn(f"{name}: more warnings in {log_path}")

    return on_status


def node_command(name: str, spec: Path, report: Path, sync_timeout_s: float | None = None) -> list[str]:
    """The single-node command (`vshp node ...`) as the launcher runs it: everything about the
    run comes with the run spec (run.json)."""
    cmd = [sys.executable, "-m", "vshp_ros.cli", "node", name, "--backend", "dds", "--spec", str(spec),
           "--report", str(report), "--control", "stdin", "--expect-recorder"]
    if sync_timeout_s is not None:
        cmd += ["--sync-timeout", repr(sync_timeout_s)]
    return cmd


def run_distributed(spec: Any, partial_dir: Path, progress: Callable[[int, int], None] | None = None,
                    sync_timeout_s: float | None = None, *, sigterm_timeout_s: float = SIGTERM_TIMEOUT_S,
                    sigkill_timeout_s: float = SIGKILL_TIMEOUT_S,
                    local_nodes: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Run the run spec's nodes (transport/spec.RunSpec, written as partial_dir/run.json) as
    separate processes; leave the bag at partial_dir/bag; return the
    transport's metrics (per node: step times, latency, missed deadlines or sync timeouts,
    rejected and stale counts; recorder counts against what was sent). On any failure or
    interrupt, partial_dir is kept with failure.json and the closed bag, and the error (a
    LaunchError, or KeyboardInterrupt for SIGINT/SIGTERM) names it. Every process is stopped
    as transport/supervisor.py does: STOP on stdin, SIGTERM to its group after
    `sigterm_timeout_s`, SIGKILL after `sigkill_timeout_s` more (defaults: transport/timeouts.py).
    `local_nodes`: the nodes this host runs (None: all); the others run on hosts that `vshp join`
    (dds/split.py: one more child, the link to those hosts, stands for them)."""
    from ...settings.transport import SECTION, DdsTransportSettings
    from ..spec import RUN_SPEC

    partial = Path(partial_dir)
    logs = partial / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    spec_path = partial / RUN_SPEC
    if not spec_path.exists():
        spec.write(spec_path)
    # for operators and `vshp node --params-file/--schedule` by hand (README "Outputs"); no
    # process of the run reads them: each reads run.json
    spec.config().dump(partial / "params.yaml")
    spec.schedule.write(partial / "schedule.json")
    transport = spec.config().node(SECTION, DdsTransportSettings)
    if sync_timeout_s is None:
        sync_timeout_s = transport.sync_timeout_s
    schedule, n_ticks, clock, rtf, duration_s = spec.schedule, spec.n_ticks, spec.clock, spec.rtf, spec.duration_s
    env = child_env()
    children: list[ChildProcess] = []
    recorder: ChildProcess | None = None
    start_wall = time.perf_counter()
    state = {"phase": "start-up"}

    def start(sup: Supervisor, name: str, cmd: list[str], expect_exit: Exit) -> ChildProcess:
        log_path = logs / f"{name}.log"
        return sup.start(name, cmd, log_path, env, protocol=True, stop_request=STOP_LINE, expect_exit=expect_exit,
                         report_path=logs / f"{name}.json", on_status=_warnings_of(name, log_path),
                         ok_exit=(EXIT_OK, EXIT_DEGRADED))  # degraded: judged from the reports (health.py)

    # SIGTERM is a KeyboardInterrupt (supervisor.Terminated) here: the orchestrator installs
    # that handler once for the whole run (supervisor.sigterm_raises)
    try:
        with Supervisor(handle_sigterm=False, sigterm_timeout_s=sigterm_timeout_s,
                        sigkill_timeout_s=sigkill_timeout_s) as sup:
            recorder = start(sup, "recorder",
                             [sys.executable, "-m", "vshp_ros.transport.dds.recorder", "--out",
                              str(partial / "bag"), "--spec", str(spec_path), "--control", "stdin",
                              "--report", str(logs / "recorder.json"),
                              "--flush-s", repr(transport.recorder_flush_s)], Exit.NEVER)
            here, link_cmd = split_plan(spec, spec_path, local_nodes, logs)
            for name in here:
                children.append(start(sup, name, node_command(
                    name, spec_path, logs / f"{name}.json", sync_timeout_s), Exit.AFTER_DONE))
            if link_cmd:  # the other hosts' nodes, as one child (dds/hosts.py owner)
                children.append(start(sup, "hosts", link_cmd, Exit.AFTER_DONE))
            (logs / "pids.json").write_text(json.dumps(sup.pids()))
            sup.wait_ready()
            ready_s = time.perf_counter() - start_wall
            t0 = time.time() + (REALTIME_START_DELAY_S if clock == "realtime" else 0.0)
            run_start = time.perf_counter()
            for c in children:
                c.send(f"GO {t0!r}")
            (logs / "running").write_text(f"{t0!r}\n")  # for operators (and tests): past start-up
            state["phase"] = "running"
            restarter = Restarter(sup, children, transport.restart, clock, t0, logs, warn)
            sup.follow(lambda: all(c.finished() for c in children), run_limit_s(clock, duration_s, rtf),
                       progress=progress, source=progress_source(children), recover=restarter)
            for c in children:
                if not c.report().get("completed", False):
                    raise LaunchError(c.failure("stopped before the end of the run"))
            if progress is not None and progress_source(children).progress[0] != n_ticks:
                progress(n_ticks, n_ticks)
            run_s = time.perf_counter() - run_start
            state["phase"] = "closing the bag"
            recorder.request_stop()
            if recorder.wait(RECORDER_CLOSE_TIMEOUT_S) is None:
                raise LaunchError(recorder.failure(
                    f"did not close the bag within {RECORDER_CLOSE_TIMEOUT_S:.0f} s"))
            if recorder.returncode != 0:
                raise LaunchError(recorder.failure("failed"))
        metrics = _metrics(with_remote_nodes(children), recorder, schedule, clock, rtf, n_ticks, ready_s, run_s)
        note_link_losses(metrics, with_remote_nodes(children), warn)
        metrics["transport"]["restarts"] = restarter.report()
        metrics["transport"]["run_id"] = schedule.run_id
        metrics["transport"]["namespace"] = schedule.namespace
        state["phase"] = "checks after the run"
        _check(metrics, transport, clock)
        return metrics
    except KeyboardInterrupt as err:
        what = "SIGTERM" if isinstance(err, Terminated) else "SIGINT (Ctrl-C)"
        _attach(err, _failure(partial, "interrupted", f"interrupted by {what}", state["phase"], children, recorder))
        err.args = (f"interrupted by {what} while {state['phase']}",)
        raise
    except LaunchError as err:
        err.failure = {**_failure(partial, "failed", str(err), state["phase"], children, recorder,
                                  getattr(err, "metrics", None)), **err.failure}
        raise
    except Exception as err:  # a bug: it keeps its type and traceback; the run's state goes with it
        _attach(err, _failure(partial, "failed", f"{type(err).__name__}: {err}", state["phase"], children,
                              recorder))
        raise


def _attach(err: BaseException, failure: dict[str, Any]) -> None:
    """Give an exception on its way up what failure.json is to say (the orchestrator writes it)."""
    with contextlib.suppress(AttributeError, TypeError):  # an exception type that takes no attributes
        err.failure = failure  # type: ignore[attr-defined]


def _check(metrics: dict[str, Any], transport: Any, clock: str) -> None:
    """Fail (LaunchError carrying the metrics) or warn about what went wrong in a run that
    reached its end: lost messages, sync timeouts, rejected and foreign inputs."""
    tr = metrics["transport"]
    problems = []
    lost = tr["recorder"]["lost"]
    if lost:
        text = "the recorder lost " + ", ".join(f"{n} on {t}" for t, n in sorted(lost.items()))
        if clock == "sync":
            problems.append(text + " (the bag and timeseries.csv would have gaps)")
        else:
            warn(text + " (realtime: the bag has gaps there)")
    timeouts = sum(tr["sync_timeouts"].values())
    if timeouts:
        per = ", ".join(f"{n} {k}" for n, k in tr["sync_timeouts"].items() if k)
        text = f"{timeouts} sync timeout(s) ({per}): those steps were not lockstep"
        if timeouts > transport.max_sync_timeouts:
            problems.append(f"{text}; more than dds_transport.max_sync_timeouts = {transport.max_sync_timeouts}")
        else:
            warn(text)
    foreign = {n: k for n, k in tr.get("foreign", {}).items() if k}
    if foreign:
        text = ("messages from writers outside this run were rejected: "
                + ", ".join(f"{n} {k}" for n, k in foreign.items())
                + " (another run or publisher on this domain; see README 'Faults and isolation')")
        if transport.foreign_inputs == "fail":
            problems.append(text + "; dds_transport.foreign_inputs = fail")
        else:
            warn(text)
    second = tr.get("second_writers", {})
    if second:
        text = ("a second writer claimed this run on a topic with one producer: "
                + ", ".join(f"{t} ({n} writer(s), "
                            f"{sum(w['messages'] for w in tr['recorder']['writers'][t]['second_writers'].values())}"
                            " messages)" for t, n in second.items())
                + "; kept apart in the bag (TOPIC/second_writer_N), not in timeseries.csv")
        if transport.foreign_inputs == "fail":
            problems.append(text + "; dds_transport.foreign_inputs = fail")
        else:
            warn(text)
    other = {n: {r: k for r, k in by.items() if r != "foreign"} for n, by in tr.get("rejected_by_reason", {}).items()}
    other = {n: by for n, by in other.items() if by}
    if other:
        warn("rejected inputs: " + "; ".join(f"{n} " + ", ".join(f"{r} {k}" for r, k in by.items())
                                             for n, by in other.items()))
    if problems:
        err = LaunchError("; ".join(problems))
        err.metrics = metrics  # type: ignore[attr-defined]
        raise err


def _failure(partial: Path, status: str, message: str, phase: str, children: list[ChildProcess],
             recorder: ChildProcess | None, metrics: dict[str, Any] | None = None) -> dict[str, Any]:
    """What failure.json says of a distributed run: what happened, in which phase, each
    process's exit status and report, the bag's state (the orchestrator writes the file)."""
    procs = {}
    for c in [*children, *([recorder] if recorder else [])]:
        rep = c.report()
        procs[c.name] = {"exit_status": c.returncode, "log": str(c.log_path),
                         "completed": rep.get("completed"), "steps": rep.get("steps"),
                         "last_tick": rep.get("last_tick"), "error": rep.get("error"),
                         **({"recorded": rep.get("recorded")} if c is recorder else {})}
    bag = partial / "bag"
    body = {"status": status, "message": message, "phase": phase,
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "bag": str(bag), "bag_closed": (bag / "metadata.yaml").exists(), "processes": procs}
    if metrics is not None:
        body["metrics"] = metrics
    return body


def _by_reason(report: dict[str, Any]) -> dict[str, int]:
    out: dict[str, int] = {}
    for by in report.get("rejected_by_reason", {}).values():
        for reason, n in by.items():
            out[reason] = out.get(reason, 0) + n
    return out


def _metrics(children: list[ChildProcess], recorder: ChildProcess | None, schedule: Schedule, clock: str, rtf: float,
             n_ticks: int, ready_s: float, run_s: float) -> dict[str, Any]:
    reports = {c.name: c.report() for c in children}
    rec = recorder.report() if recorder else {}
    recorded = rec.get("recorded", {})
    sent: dict[str, int] = {}
    for r in reports.values():
        for topic, n in r.get("sent", {}).items():
            sent[topic] = sent.get(topic, 0) + n
    nodes: dict[str, Any] = {}
    for name, r in reports.items():
        entry = dict(r.get("diagnostics", {}))
        entry.update(step_time_ms=r.get("step_time_ms"), steps=r.get("steps"), latency_ms=r.get("latency_ms"),
                     rejected=sum(r.get("rejected", {}).values()), stale_steps=sum(r.get("stale_steps", {}).values()),
                     sent=r.get("sent"), wall_s=r.get("wall_s"), cpu_s=r.get("cpu_s"),
                     rejected_by_reason=_by_reason(r), foreign_writers=r.get("foreign_writers", {}))
        if "sync" in r:
            entry["sync"] = r["sync"]
        if "realtime" in r:
            entry["missed_deadlines"] = r["realtime"]["missed_deadlines"]
            entry["skipped_ticks"] = r["realtime"]["skipped_ticks"]
            entry["start_lateness_ms"] = r["realtime"]["start_lateness_ms"]
            entry["miss_causes"] = r["realtime"].get("miss_causes", {})  # transport/realtime.MISS_CAUSES
        if "gc" in r:
            entry["gc"] = r["gc"]
        nodes[name] = entry
    # publish->receive latency per topic and consumer (DDS source timestamp to take)
    latency: dict[str, Any] = {}
    for topic, _type, _qos in schedule.topics():
        per = {n: r["latency_ms"][topic] for n, r in reports.items()
               if r.get("latency_ms", {}).get(topic, {}).get("n")}
        if per:
            latency[topic] = per
    measurement = list(latency.get("/vshp/plant/measurement", {}).values())
    transport: dict[str, Any] = {
        "clock": clock, "processes": len(children) + 1, "ticks": n_ticks,
        "start_up_s": ready_s, "run_wall_s": run_s,
        "simulated_per_wall": (n_ticks * schedule.tick_s / run_s) if run_s > 0 else None,
        "missed_deadlines": {n: e.get("missed_deadlines", 0) for n, e in nodes.items()},
        "sync_timeouts": {n: e.get("sync", {}).get("timeouts", 0) for n, e in nodes.items()},
        "rejected": {n: e["rejected"] for n, e in nodes.items()},
        # per node, per reason (nodes/base.py REJECT_REASONS), over its inputs
        "rejected_by_reason": {n: _by_reason(r) for n, r in reports.items()},
        "foreign": {n: sum(r.get("foreign", {}).values()) for n, r in reports.items()},
        "stale_steps": {n: e["stale_steps"] for n, e in nodes.items()},
        "step_time_ms": {n: e["step_time_ms"] for n, e in nodes.items()},
        "latency_ms": latency,
        "measurement_latency_ms": {  # the plant measurement, over its consumers
            "p50_median_consumer": (sorted(s["p50"] for s in measurement)[len(measurement) // 2]
                                    if measurement else None),
            "p99_worst_consumer": max(s["p99"] for s in measurement) if measurement else None,
        },
        "cpu_s": {**{n: e.get("cpu_s") for n, e in nodes.items()}, "recorder": rec.get("cpu_s")},
        # lost: sent by the run's nodes but not in the bag; foreign: in the bag from other publishers
        "recorder": {"recorded": recorded, "sent": sent,
                     "lost": {t: n - recorded.get(t, 0) for t, n in sent.items() if n > recorded.get(t, 0)},
                     "foreign": {t: n - sent.get(t, 0) for t, n in recorded.items() if n > sent.get(t, 0)},
                     "rejected_foreign": rec.get("foreign", {}), "rejected": rec.get("rejected", {}),
                     "writers": rec.get("writers", {})},
        # writers claiming the run on a topic with one producer, beside its own (dds/writers.py)
        "second_writers": {t: len(w["second_writers"]) for t, w in rec.get("writers", {}).items()
                           if w["second_writers"]},
    }
    if clock == "realtime":
        transport["realtime_factor"] = rtf
    return {"clock": clock, "nodes": nodes, "transport": transport}


__all__ = ["LaunchError", "node_command", "run_distributed", "summary"]
