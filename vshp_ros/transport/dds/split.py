"""A run split over hosts, on the owner's side (`vshp run SCENARIO --backend dds --nodes
N,...`; the other hosts `vshp join`, dds/join.py): which nodes start here, the one child that
stands for the other hosts' nodes (the owner link of dds/hosts.py), and their reports in the
run's metrics as if they had run here. No DDS library is loaded here (as the launcher)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ...errors import InputError

#: the name `--nodes` gives the recorder (it always runs on the owner host: the run folder is there)
RECORDER = "recorder"
#: the owner link's child name
LINK = "hosts"


def check_nodes(nodes: tuple[str, ...]) -> None:
    """--nodes names known nodes (or the recorder), each once; InputError otherwise."""
    from ...nodes.registry import ALL_NODES

    unknown = [n for n in nodes if n not in (*ALL_NODES, RECORDER)]
    if unknown:
        raise InputError(f"--nodes {','.join(unknown)}: unknown node; known: {', '.join((*ALL_NODES, RECORDER))}")
    if len(set(nodes)) != len(nodes) or not nodes:
        raise InputError(f"--nodes {','.join(nodes)}: name each node of this host once")


def split_plan(spec: Any, spec_path: Path, local_nodes: tuple[str, ...] | None,
               logs: Path) -> tuple[list[str], list[str] | None]:
    """(the nodes started here, the owner link's command or None when every node runs here)."""
    if local_nodes is None:
        return list(spec.node_names), None
    here = [n for n in local_nodes if n != RECORDER]
    stray = [n for n in here if n not in spec.node_names]
    if stray:
        raise InputError(f"--nodes {','.join(stray)}: not a node of scenario {spec.scenario_name} "
                         f"({', '.join(spec.node_names)})")
    remote = [n for n in spec.node_names if n not in here]
    if not remote:
        return here, None
    return here, [sys.executable, "-m", "vshp_ros.transport.dds.hosts", "owner", "--spec", str(spec_path),
                  "--remote", ",".join(remote), "--recorder", "--report", str(logs / f"{LINK}.json")]


def progress_source(children: list[Any]) -> Any:
    """The child whose VSHP_PROGRESS is the run's: the plant, here or (through the link) elsewhere."""
    for c in children:
        if c.name == "plant_simulator":
            return c
    return next((c for c in children if c.name == LINK), children[0])


class RemoteNode:
    """A node another host ran, as the metrics see a child: its name and its report."""

    def __init__(self, name: str, report: dict[str, Any]):
        self.name, self._report = name, report

    def report(self) -> dict[str, Any]:
        return self._report


def with_remote_nodes(children: list[Any]) -> list[Any]:
    """The children, the owner link replaced by the remote nodes it reported."""
    out = []
    for c in children:
        if c.name == LINK:
            out += [RemoteNode(n, r) for n, r in c.report().get("nodes", {}).items()]
        else:
            out.append(c)
    return out


#: per (topic, consumer): this many of the producers' messages may be sent after the consumer's
#: last step (its final tick's, or a slow producer's last one) and are not counted as lost
TAIL_ALLOWANCE = 1


def lost_on_link(nodes: list[Any]) -> dict[str, dict[str, int]]:
    """{topic: {consumer: n}}: messages the run's producers sent that a consumer never took,
    beyond TAIL_ALLOWANCE (a node's report: "sent" per output, "taken" per input)."""
    reports = {c.name: c.report() for c in nodes}
    sent: dict[str, int] = {}
    for r in reports.values():
        for topic, n in r.get("sent", {}).items():
            sent[topic] = sent.get(topic, 0) + n
    out: dict[str, dict[str, int]] = {}
    for name, r in reports.items():
        for topic, taken in r.get("taken", {}).items():
            missing = sent.get(topic, 0) - taken - TAIL_ALLOWANCE
            if missing > 0:
                out.setdefault(topic, {})[name] = missing
    return out


def note_link_losses(metrics: dict[str, Any], nodes: list[Any], warn: Any) -> None:
    """metrics["transport"]["lost_on_link"], and a warning per topic that lost messages."""
    lost = lost_on_link(nodes)
    metrics["transport"]["lost_on_link"] = lost
    for topic, by in sorted(lost.items()):
        warn(f"{sum(by.values())} message(s) on {topic} never reached "
             + ", ".join(f"{n} ({k})" for n, k in sorted(by.items()))
             + " (lost on the link, or overwritten in a full reader queue); metrics.json transport.lost_on_link")
