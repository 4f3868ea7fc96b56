"""The link between the hosts of one run split over machines (docs/architecture.md §6, README
"Nodes on separate machines"): a small DDS process on each host, beside the nodes.

- owner (`vshp run ... --nodes N,...`, started by the launcher like a node): offers the run
  spec on OFFER_TOPIC (RELIABLE, TRANSIENT_LOCAL: a host that joins later still gets it), says
  VSHP_READY once every other host has reported its nodes ready (their peers matched, so the
  whole graph is up), passes the launcher's "GO <t0>" on to them (CONTROL_TOPIC), relays the
  plant's progress if the plant runs elsewhere, and ends with VSHP_DONE once every remote node
  is done, its report (with every remote node's report) in --report. A remote node that fails,
  or a host that goes silent for HOST_SILENCE_S, ends it with exit status 1 and the reason in its
  report: the launcher fails the run with it, exactly as for a local node.
- member (`vshp join`, transport/dds/join.py, starts it): takes the offer, writes run.json,
  prints `VSHP_OFFER {json}`; then publishes its host's state on STATUS_TOPIC at least every
  HEARTBEAT_S (the lines "READY", "PROGRESS k n", "DONE report.json", "FAILED text" on stdin),
  and prints `VSHP_GO t0` / `VSHP_STOP reason` when the owner says so (or the owner is lost).

Every sample is JSON in a std_msgs/String on a hidden topic (`/_vshp/...`) and carries the
run id; only the run's writers are trusted after the offer (schedule.trusted_run).
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
import threading
import time
from pathlib import Path
from queue import Empty, Queue
from typing import Any

from ...errors import InputError
from ...exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from ..schedule import trusted_run
from .node_main import _status
from .start import START_TYPE

OFFER_TOPIC, STATUS_TOPIC, CONTROL_TOPIC = "/_vshp/run_offer", "/_vshp/run_hosts", "/_vshp/run_control"
#: a member publishes its state at least this often (seconds)
HEARTBEAT_S = 0.5
#: a host silent this long during a run is lost (seconds)
HOST_SILENCE_S = 5.0
#: the owner's offer is awaited this long by default (seconds)
OFFER_WAIT_S = 120.0
#: a host's last state is kept for its peers at most this long after it is done (seconds)
LINGER_S = 10.0
log = logging.getLogger("vshp_ros.hosts")


def _msg(body: dict[str, Any]) -> Any:
    from ... import messages as m

    return m.msg_class(START_TYPE)(data=json.dumps(body))


def _bodies(reader: Any, run_id: str | None) -> list[dict[str, Any]]:
    """The JSON bodies waiting on `reader` from writers of run `run_id` (None: any)."""
    from ... import messages as m

    out = []
    for data, info in reader.take_cdr():
        if run_id is not None and not trusted_run(reader.writer_run(info), run_id):
            continue
        try:
            body = json.loads(m.deserialize(data, START_TYPE).data)
        except (ValueError, TypeError, AttributeError):
            continue
        if isinstance(body, dict) and (run_id is None or body.get("run_id") == run_id):
            out.append(body)
    return out


def _stdin_lines() -> Queue:
    q: Queue = Queue()

    def read() -> None:
        for line in sys.stdin:
            q.put(line.strip())
        q.put("EOF")

    threading.Thread(target=read, daemon=True).start()
    return q


def _write_report(path: str | None, body: dict[str, Any]) -> None:
    if path:
        Path(path).write_text(json.dumps(body, indent=1))


# -- the owner ------------------------------------------------------------------------------------
def owner(args: argparse.Namespace) -> int:
    from ..spec import RunSpec
    from .participant import RosParticipant

    spec = RunSpec.read(args.spec)
    remote = [n for n in args.remote.split(",") if n]
    run_id = spec.run_id
    dp = RosParticipant(None, run_id=run_id)
    offer = dp.writer(OFFER_TOPIC, START_TYPE, "latched")
    control = dp.writer(CONTROL_TOPIC, START_TYPE, "latched")
    status = dp.reader(STATUS_TOPIC, START_TYPE, "latched", depth=1000, wait=False)
    offer.publish(_msg({"kind": "offer", "run_id": run_id, "owner": socket.gethostname(), "remote": remote,
                        "recorder": args.recorder, "spec": spec.to_dict()}))
    hosts: dict[str, dict[str, Any]] = {}  # host -> its newest state
    heard: dict[str, float] = {}
    lines = _stdin_lines()
    report: dict[str, Any] = {"remote": remote, "hosts": {}, "nodes": {}, "completed": False}

    def fail(text: str) -> int:
        report["error"] = text
        _write_report(args.report, report)
        log.error("%s", text)
        control.publish(_msg({"kind": "stop", "run_id": run_id, "reason": text}))
        control.wait_for_acks(2.0)
        return EXIT_FAILED

    def poll() -> str | None:
        """Take the hosts' states; a failure's text, if one failed or went silent."""
        now = time.monotonic()
        for body in _bodies(status, run_id):
            host = str(body.get("host"))
            hosts[host], heard[host] = body, now
            report["hosts"][host] = {"nodes": body.get("nodes"), "state": body.get("state")}
            if body.get("state") == "failed":
                return f"on host {host}: {body.get('error')}"
        for host, t in heard.items():
            if now - t > HOST_SILENCE_S and hosts[host].get("state") != "done":
                names = ", ".join(hosts[host].get("nodes", []))
                return f"host {host} ({names}) silent for {HOST_SILENCE_S:.0f} s: lost"
        return None

    def claimed(state: str) -> set[str]:
        return {n for b in hosts.values() if b.get("state") in state.split("|") for n in b.get("nodes", [])}

    going = False
    shown = (0, 0)
    while True:
        problem = poll()
        if problem:
            return fail(problem)
        try:
            line = lines.get(timeout=0.05)
        except Empty:
            line = ""
        if line == "EOF" or line.startswith("STOP"):
            control.publish(_msg({"kind": "stop", "run_id": run_id, "reason": "the owner stopped the run"}))
            control.wait_for_acks(2.0)
            _write_report(args.report, report)
            return EXIT_OK
        if line.startswith("GO") and not going:
            going = True
            control.publish(_msg({"kind": "go", "run_id": run_id, "t0": float(line.split()[1])}))
        if not going:
            if set(remote) <= claimed("ready|running") and "ready" not in report:
                report["ready"] = True
                _status("VSHP_READY " + json.dumps({"node": "hosts", "hosts": sorted(hosts)}))
            continue
        for body in hosts.values():
            prog = body.get("progress")
            if prog and tuple(prog) != shown and "plant_simulator" in body.get("nodes", []):
                shown = tuple(prog)
                _status(f"VSHP_PROGRESS {shown[0]} {shown[1]}")
        if set(remote) <= claimed("done"):
            for body in hosts.values():
                report["nodes"].update(body.get("reports", {}))
            report["completed"] = all(r.get("completed") for n, r in report["nodes"].items() if n in remote)
            _write_report(args.report, report)
            control.publish(_msg({"kind": "closed", "run_id": run_id}))
            control.wait_for_acks(2.0)
            _status("VSHP_DONE " + json.dumps({"node": "hosts"}))
            return EXIT_OK


# -- a member -------------------------------------------------------------------------------------
def _offers(wait_s: float, run_id: str | None, namespace: str | None) -> dict[str, Any]:
    """The run offer to join: the only one on the domain (or the one with `run_id`/`namespace`)."""
    from .participant import RosParticipant

    dp = RosParticipant(None)
    try:
        reader = dp.reader(OFFER_TOPIC, START_TYPE, "latched", depth=100, wait=False)
        seen: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + wait_s
        settle = None
        while time.monotonic() < deadline:
            for body in _bodies(reader, None):
                spec = body.get("spec", {})
                if body.get("kind") != "offer" or (run_id and body.get("run_id") != run_id) \
                        or (namespace and spec.get("namespace") != namespace):
                    continue
                seen[str(body.get("run_id"))] = body
                settle = settle or time.monotonic() + 1.0  # other owners' offers, if any, arrive together
            if settle is not None and time.monotonic() > settle:
                break
            time.sleep(0.05)
    finally:
        dp.close()
    if not seen:
        raise InputError(f"no run offered on ROS_DOMAIN_ID within {wait_s:.0f} s: start `vshp run ... --nodes ...` "
                         "on the owner host first (same domain, a Cyclone config that reaches it: --peer)")
    if len(seen) > 1:
        raise InputError("several runs offered: " + ", ".join(
            f"{r} ({b.get('spec', {}).get('scenario_name')} on {b.get('owner')})" for r, b in sorted(seen.items()))
            + "; choose one with --run-id")
    return next(iter(seen.values()))


def member(args: argparse.Namespace) -> int:
    from ..spec import RUN_SPEC, RunSpec
    from .participant import RosParticipant

    try:
        offer = _offers(args.wait, args.run_id, args.namespace)
        spec = RunSpec.from_dict(offer["spec"])
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(f"the run offer is not a run spec this vshp_ros reads: {err}") from None
    remote = list(offer.get("remote", []))
    nodes = [n for n in args.nodes.split(",") if n] if args.nodes else remote
    wrong = [n for n in nodes if n not in remote]
    if wrong:
        raise InputError(f"--nodes {','.join(wrong)}: not this host's to run (run {spec.run_id} of "
                         f"{offer.get('owner')} leaves {', '.join(remote) or 'nothing'} to other hosts)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec.write(out / RUN_SPEC)
    host = args.host or socket.gethostname()
    _status("VSHP_OFFER " + json.dumps({"spec": str(out / RUN_SPEC), "nodes": nodes, "owner": offer.get("owner"),
                                        "recorder": bool(offer.get("recorder")), "run_id": spec.run_id}))
    run_id = spec.run_id
    dp = RosParticipant(None, run_id=run_id)
    status = dp.writer(STATUS_TOPIC, START_TYPE, "latched")
    control = dp.reader(CONTROL_TOPIC, START_TYPE, "latched", depth=100, wait=False)
    lines = _stdin_lines()
    state: dict[str, Any] = {"kind": "host", "run_id": run_id, "host": host, "nodes": nodes, "state": "starting"}
    sent = 0.0
    owner_seen = False
    done_at = None
    while True:
        try:
            line = lines.get(timeout=0.05)
        except Empty:
            line = ""
        word, _, rest = line.partition(" ")
        changed = bool(word)
        if word == "READY":
            state["state"] = "ready"
        elif word == "RUNNING":
            state["state"] = "running"
        elif word == "PROGRESS":
            state["progress"] = [int(x) for x in rest.split()]
        elif word == "DONE":
            state["state"], state["reports"] = "done", json.loads(Path(rest).read_text())
            done_at = time.monotonic()
        elif word == "FAILED":
            state["state"], state["error"] = "failed", rest
            done_at = time.monotonic()
        elif word == "EOF":
            return EXIT_OK
        if changed or time.monotonic() - sent >= HEARTBEAT_S:
            state["seq"] = state.get("seq", 0) + 1
            status.publish(_msg(state))
            sent = time.monotonic()
        owner_seen = owner_seen or control.matched() > 0
        if owner_seen and control.matched() == 0 and state["state"] not in ("done", "failed"):
            _status("VSHP_STOP the owner host is lost (its run control left the domain)")
            owner_seen = False
        for body in _bodies(control, run_id):
            if body.get("kind") == "go":
                _status(f"VSHP_GO {float(body['t0'])!r}")
            elif body.get("kind") == "stop":
                _status(f"VSHP_STOP {body.get('reason', 'stopped by the owner')}")
            elif body.get("kind") == "closed" and done_at is not None:
                status.wait_for_acks(2.0)
                return EXIT_OK
        if done_at is not None and time.monotonic() - done_at > LINGER_S:
            return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vshp_ros.transport.dds.hosts")
    sub = p.add_subparsers(dest="role", required=True)
    o = sub.add_parser("owner")
    o.add_argument("--spec", required=True)
    o.add_argument("--remote", required=True, help="the nodes other hosts run, comma-separated")
    o.add_argument("--recorder", action="store_true", help="the owner records the bag (nodes expect a recorder)")
    o.add_argument("--report")
    m = sub.add_parser("member")
    m.add_argument("--out", required=True)
    m.add_argument("--nodes")
    m.add_argument("--run-id")
    m.add_argument("--namespace")
    m.add_argument("--host")
    m.add_argument("--wait", type=float, default=OFFER_WAIT_S)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"[%(levelname)s] hosts ({args.role}): %(message)s",
                        stream=sys.stderr)
    try:
        return owner(args) if args.role == "owner" else member(args)
    except InputError as err:
        print(f"vshp join: error: {err}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
