"""`vshp join`: run this host's part of a run that another host owns (README "Nodes on separate
machines", docs/multi-host.md).

    vshp run load-step-1pct --backend dds --nodes plant_simulator,recorder    # the owner host
    vshp join                                                               # every other host

The owner's `vshp run` plans the run (config, schedule, run id, namespace) and offers its run
spec over DDS; `vshp join` takes it (transport/dds/hosts.py, a member link process), writes it to
--out/run.json and starts this host's nodes with it, exactly as the owner's launcher starts its
own (`vshp node NAME --spec run.json --control stdin`), under transport/supervisor.py. Once
they are ready (their peers matched: the whole graph is up) it tells the owner, waits for its
"GO", and reports progress, the end, or the first failure back; the owner writes the results
and fails the run loudly if a node here fails (exit status as for a one-host run). SIGINT or
SIGTERM stops this host's nodes and tells the owner.

This process loads no DDS library itself (as the launcher): the link child does.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from pathlib import Path
from queue import Empty, Queue
from typing import Any

from ...errors import InputError
from ...exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from ..supervisor import STOP_LINE, ChildProcess, Exit, LaunchError, Supervisor, child_env
from ..timeouts import POLL_S, READY_TIMEOUT_S, run_limit_s
from .hosts import LINGER_S, OFFER_WAIT_S


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vshp join", description=__doc__.split("\n\n")[0])
    p.add_argument("--nodes", help="the nodes this host runs, comma-separated (default: every node the owner "
                   "left to other hosts)")
    p.add_argument("--out", help="folder for run.json and this host's logs (default runs/join-HOST)")
    p.add_argument("--run-id", metavar="ID", help="join this run (when several are offered on the domain)")
    p.add_argument("--namespace", metavar="NS", help="join the run under this namespace")
    p.add_argument("--host", help="this host's name in the owner's messages (default: the hostname)")
    p.add_argument("--wait", type=float, default=OFFER_WAIT_S, metavar="S",
                   help=f"wait at most S seconds for the owner's offer (default {OFFER_WAIT_S:.0f})")
    from .netcfg import add_network_flags

    add_network_flags(p)
    return p


def _say(text: str) -> None:
    print(f"vshp join: {text}", file=sys.stderr, flush=True)


def _event(events: Queue, link: ChildProcess, words: tuple[str, ...], timeout_s: float,
           sup: Supervisor | None = None) -> tuple[str, str]:
    """The link's next status line starting with one of `words` (word, rest)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = events.get(timeout=POLL_S)
        except Empty:
            if link.returncode is not None and events.empty():
                if link.returncode == EXIT_USAGE:
                    link._drain()
                    lines = [ln for ln in link.log_path.read_text().splitlines() if "error:" in ln]
                    raise InputError(lines[-1].split("error:", 1)[1].strip() if lines else "the run offer") from None
                raise LaunchError(link.failure("exited")) from None
            if sup is not None:
                sup.check()
            continue
        word, _, rest = line.partition(" ")
        if word in words:
            return word, rest
    raise LaunchError(f"no {' or '.join(words)} from the owner within {timeout_s:.0f} s")


def run_join(args: argparse.Namespace) -> int:
    from .launcher import node_command

    host = args.host or socket.gethostname()
    out = Path(args.out or f"runs/join-{host}")
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = child_env()
    events: Queue = Queue()
    link_cmd = [sys.executable, "-m", "vshp_ros.transport.dds.hosts", "member", "--out", str(out),
                "--wait", repr(args.wait), "--host", host]
    for flag, value in (("--nodes", args.nodes), ("--run-id", args.run_id), ("--namespace", args.namespace)):
        if value:
            link_cmd += [flag, value]
    children: list[ChildProcess] = []
    with Supervisor(handle_sigterm=True) as sup:
        link = sup.start("hosts", link_cmd, logs / "hosts.log", env, protocol=True, stop_request=None,
                         expect_exit=Exit.ZERO, on_status=events.put)
        try:
            _, rest = _event(events, link, ("VSHP_OFFER",), args.wait + 30.0)
            offer = json.loads(rest)
            _say(f"joining run {offer['run_id']} of {offer['owner']}: {', '.join(offer['nodes'])}")
            from ..spec import RunSpec

            spec = RunSpec.read(offer["spec"])
            for name in offer["nodes"]:
                cmd = node_command(name, Path(offer["spec"]), logs / f"{name}.json")
                if not offer.get("recorder"):
                    cmd.remove("--expect-recorder")
                children.append(sup.start(name, cmd, logs / f"{name}.log", env, protocol=True,
                                          stop_request=STOP_LINE, expect_exit=Exit.AFTER_DONE,
                                          report_path=logs / f"{name}.json"))
            sup.wait_ready(READY_TIMEOUT_S, children)
            link.send("READY")
            word, rest = _event(events, link, ("VSHP_GO", "VSHP_STOP"), READY_TIMEOUT_S, sup)
            if word == "VSHP_STOP":
                raise LaunchError(f"the owner stopped the run before it began: {rest}")
            for c in children:
                c.send(f"GO {rest}")
            link.send("RUNNING")
            _follow(sup, link, events, children, run_limit_s(spec.clock, spec.duration_s, spec.rtf))
            reports = {c.name: c.report() for c in children}
            (logs / "reports.json").write_text(json.dumps(reports))
            link.send(f"DONE {logs / 'reports.json'}")
            link.wait(LINGER_S + 5.0)
        except LaunchError as err:
            text = str(err).splitlines()[0]
            link.send(f"FAILED {text}")
            link.wait(5.0)
            _say(f"run failed: {err}")
            return EXIT_FAILED
        except KeyboardInterrupt:
            link.send(f"FAILED interrupted on host {host}")
            link.wait(5.0)
            _say("interrupted; this host's nodes stopped")
            return EXIT_INTERRUPTED
    _say(f"done: {', '.join(c.name for c in children)} completed; the results are on the owner host "
         f"(logs here in {logs}/)")
    return EXIT_OK


def _follow(sup: Supervisor, link: ChildProcess, events: Queue, children: list[ChildProcess], limit_s: float) -> None:
    deadline = time.monotonic() + limit_s
    plant = next((c for c in children if c.name == "plant_simulator"), None)
    shown: Any = None
    while not all(c.finished() for c in children):
        sup.check()
        try:
            line = events.get_nowait()
        except Empty:
            line = ""
        if line.startswith("VSHP_STOP"):
            raise LaunchError(f"the owner stopped the run: {line[len('VSHP_STOP'):].strip()}")
        if plant is not None and plant.progress != shown:
            shown = plant.progress
            link.send(f"PROGRESS {shown[0]} {shown[1]}")
        if time.monotonic() > deadline:
            raise LaunchError(f"the run did not end within {limit_s:.0f} s")
        time.sleep(POLL_S)
    for c in children:
        if not c.report().get("completed", False):
            raise LaunchError(c.failure("stopped before the end of the run"))


def main(argv: list[str] | None = None) -> int:
    from .env import check_cyclonedds_uri
    from .netcfg import apply_network_flags

    args = parser().parse_args(argv)
    try:
        apply_network_flags(args)
        check_cyclonedds_uri(ask_cyclone=True)
        return run_join(args)
    except InputError as err:
        print(f"vshp join: error: {err}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
