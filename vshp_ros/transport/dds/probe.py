"""Look at a running system from outside, on the real DDS topics, as a ROS 2 peer would: echo a
topic, list the DDS endpoints (topic and type names, QoS, USER_DATA), read the ROS 2 graph
from ros_discovery_info, publish messages. The integration tests and bench/dds.py use these
in a process of their own (never the pytest process: it may load rclpy).

    python -m vshp_ros.transport.dds.probe echo /vshp/plant/measurement --count 3
    python -m vshp_ros.transport.dds.probe graph
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from cyclonedds.builtin import (
    BuiltinDataReader,
    BuiltinTopicDcpsParticipant,
    BuiltinTopicDcpsPublication,
    BuiltinTopicDcpsSubscription,
)
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState
from cyclonedds.qos import Policy

from ... import messages as m
from ...nodes import base as topics
from .names import DISCOVERY_TOPIC, DISCOVERY_TYPE, ros_topic
from .participant import RosParticipant

TOPIC_TYPES = {
    topics.CLOCK: m.CLOCK, topics.MEASUREMENT: m.PLANT_MEASUREMENT, topics.VOLTAGE: m.VOLTAGE_PHASOR,
    topics.STATE: m.PLANT_STATE, topics.EVENTS: m.GRID_EVENT, topics.FREQUENCY: m.FREQUENCY_ESTIMATE,
    topics.POWER_BALANCE: m.POWER_BALANCE, topics.KALMAN: m.HYDRAULIC_ESTIMATE, topics.SETPOINTS: m.SETPOINTS,
    topics.MPC_DIAGNOSTICS: m.MPC_DIAGNOSTICS, topics.VSG_COMMAND: m.CONVERTER_COMMAND,
}
PROFILE = {topics.CLOCK: "clock", topics.EVENTS: "latched"}


def to_dict(msg: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in vars(msg).items():
        if key == "__msgtype__":
            continue
        if hasattr(value, "__msgtype__"):
            out[key] = to_dict(value)
        elif hasattr(value, "tolist"):
            out[key] = value.tolist()
        else:
            out[key] = value
    return out


def echo(topic: str, count: int = 1, timeout_s: float = 10.0, ros_type: str | None = None,
         participant: RosParticipant | None = None) -> list[dict[str, Any]]:
    """The first `count` messages on `topic` (fewer if the timeout passes), with the stamp in
    ns under `_stamp_ns` and the wall-clock latency (ms) under `_latency_ms`."""
    own = participant is None
    p = participant or RosParticipant(None)
    ros_type = ros_type or TOPIC_TYPES[topic]
    r = p.reader(topic, ros_type, PROFILE.get(topic, "data"), depth=max(10, count))
    out: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    try:
        while len(out) < count and time.monotonic() < deadline:
            p.wait(min(0.2, max(0.0, deadline - time.monotonic())))
            now = time.time_ns()
            for data, info in r.take_cdr():
                msg = m.deserialize(data, ros_type)
                d = to_dict(msg)
                d["_stamp_ns"] = m.stamp_ns(msg)
                d["_latency_ms"] = (now - info.source_timestamp) * 1e-6
                d["_bytes_hex"] = data[:4].hex()
                out.append(d)
    finally:
        if own:
            p.close()
    return out[:count] if count else out


def _user_data(qos: Any) -> str:
    for policy in qos:
        if isinstance(policy, Policy.Userdata):
            return policy.data.decode(errors="replace")
    return ""


def _qos_summary(qos: Any) -> dict[str, Any]:
    """reliability, durability, history (kind and depth) and whether XCDR1 is the representation."""
    out: dict[str, Any] = {}
    for policy in qos:
        scope, text = policy.__scope__, repr(policy)
        if scope == "Reliability":
            out["reliability"] = "reliable" if "Reliable" in text else "best_effort"
        elif scope == "Durability":
            out["durability"] = "transient_local" if "TransientLocal" in text else text.split(".")[-1].lower()
        elif scope == "History":
            out["history"] = f"keep_last {policy.depth}" if hasattr(policy, "depth") else "keep_all"
        elif scope == "DataRepresentation":
            out["xcdr1"] = bool(policy.use_cdrv0_representation)
    return out


def endpoints(settle_s: float = 2.0, participant: RosParticipant | None = None) -> dict[str, Any]:
    """Every participant (its USER_DATA) and every publication and subscription discovered
    within `settle_s`: topic and type names, endpoint USER_DATA, QoS."""
    own = participant is None
    p = participant or RosParticipant(None)
    readers = {kind: BuiltinDataReader(p.dp, topic) for kind, topic in (
        ("participants", BuiltinTopicDcpsParticipant), ("publications", BuiltinTopicDcpsPublication),
        ("subscriptions", BuiltinTopicDcpsSubscription))}
    time.sleep(settle_s)
    out: dict[str, Any] = {}
    alive = SampleState.Any | ViewState.Any | InstanceState.Alive
    try:
        for kind, reader in readers.items():
            samples = reader.read(N=1000, condition=ReadCondition(reader, alive))
            if kind == "participants":
                out[kind] = [{"key": str(s.key), "user_data": _user_data(s.qos)} for s in samples]
            else:
                out[kind] = [{"key": str(s.key), "participant": str(s.participant_key), "topic": s.topic_name,
                              "type": s.type_name, "user_data": _user_data(s.qos), "qos": _qos_summary(s.qos)}
                             for s in samples]
    finally:
        if own:
            p.close()
    return out


def graph(settle_s: float = 2.0, expect: list[str] | None = None, timeout_s: float = 30.0) -> dict[str, Any]:
    """The ROS 2 graph as `ros2 node list` / `ros2 node info` build it: ros_discovery_info's
    nodes with the topics of their reader and writer GIDs (looked up among the discovered
    DDS endpoints). With `expect` (full node names), wait until all of them are listed."""
    import uuid

    p = RosParticipant(None)
    deadline = time.monotonic() + timeout_s
    try:
        r = p.reader(DISCOVERY_TOPIC, DISCOVERY_TYPE, "discovery", depth=100)
        infos: dict[str, Any] = {}
        while True:
            for data, _info in r.take_cdr():
                info = m.deserialize(data, DISCOVERY_TYPE)
                infos[bytes(info.gid.data.tolist()).hex()] = info
            eps = endpoints(settle_s, participant=p)
            by_key = {e["key"]: e for kind in ("publications", "subscriptions") for e in eps[kind]}
            nodes: dict[str, Any] = {}
            for info in infos.values():
                for n in info.node_entities_info_seq:
                    def names(gids: Any, by_key: dict = by_key) -> list[str]:
                        found = []
                        for g in gids:
                            e = by_key.get(str(uuid.UUID(bytes=bytes(g.data.tolist()))))
                            found.append((ros_topic(e["topic"]) or e["topic"]) if e else "?")
                        return sorted(found)
                    full = n.node_namespace.rstrip("/") + "/" + n.node_name
                    nodes[full] = {"participant": str(uuid.UUID(bytes=bytes(info.gid.data.tolist()))),
                                   "subscribers": names(n.reader_gid_seq), "publishers": names(n.writer_gid_seq)}
            complete = all(name in nodes and "?" not in nodes[name]["subscribers"] + nodes[name]["publishers"]
                           for name in (expect or []))
            if complete or time.monotonic() > deadline:
                return {"nodes": nodes, "endpoints": eps}
    finally:
        p.close()


def stimulus(input_topic: str, fields: dict[str, Any], output_topic: str, field: str,
             duration_s: float = 1.0, period_s: float = 0.01, timeout_s: float = 30.0,
             run_id: str | None = None) -> dict[str, Any]:
    """Drive a node from outside: watch `field` of `output_topic`, then publish `fields` on
    `input_topic` every `period_s` for `duration_s`, each stamped with the newest output
    stamp (the node's own time); the field's values before and while driven. `run_id`: the
    run the probe's writers claim to belong to (None: none, a foreign publisher; "" is the
    run id of a lone `vshp node`)."""
    p = RosParticipant("vshp_probe", run_id=run_id)
    try:
        w = p.writer(input_topic, TOPIC_TYPES[input_topic], PROFILE.get(input_topic, "data"))
        r = p.reader(output_topic, TOPIC_TYPES[output_topic], PROFILE.get(output_topic, "data"), depth=1000)
        p.announce()
        deadline = time.monotonic() + timeout_s
        before: list[float] = []
        stamp = None
        while len(before) < 20 and time.monotonic() < deadline:
            p.wait(0.1)
            for msg in r.take():
                before.append(getattr(msg, field))
                stamp = m.stamp_ns(msg)
        if not before:
            raise TimeoutError(f"no message on {output_topic} within {timeout_s} s")
        p.wait_matched({w: 1}, timeout_s)
        after: list[float] = []
        end = time.monotonic() + duration_s
        sent = 0
        while time.monotonic() < end:
            w.publish(m.make(TOPIC_TYPES[input_topic], stamp * 1e-9, **fields))
            sent += 1
            time.sleep(period_s)
            for msg in r.take():
                after.append(getattr(msg, field))
                stamp = m.stamp_ns(msg)
        return {"before": before, "after": after, "sent": sent}
    finally:
        p.close()


def publish(topic: str, fields: dict[str, Any], count: int = 1, period_s: float = 0.0,
            stamp_from: str | None = None, stamp_s: float = 0.0, match_timeout_s: float = 10.0,
            min_matched: int = 1, run_id: str | None = None, stamp_offset_s: float = 0.0) -> int:
    """Publish `count` messages on `topic` with `fields`, stamped at `stamp_s` or at the newest
    stamp seen on `stamp_from` (plus `stamp_offset_s`); how many were sent. `run_id` as in
    `stimulus`."""
    p = RosParticipant("vshp_probe", run_id=run_id)
    try:
        w = p.writer(topic, TOPIC_TYPES[topic], PROFILE.get(topic, "data"))
        src = p.reader(stamp_from, TOPIC_TYPES[stamp_from]) if stamp_from else None
        p.announce()
        p.wait_matched({w: min_matched}, match_timeout_s)
        t = stamp_s
        for i in range(count):
            if src is not None:
                deadline = time.monotonic() + 2.0
                while True:
                    got = src.take()
                    if got:
                        t = m.stamp_ns(got[-1]) * 1e-9
                        break
                    if time.monotonic() > deadline:
                        break
                    p.wait(0.05)
            w.publish(m.make(TOPIC_TYPES[topic], t + stamp_offset_s, **fields))
            if period_s and i < count - 1:
                time.sleep(period_s)
        w.wait_for_acks(5.0)
        return count
    finally:
        p.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vshp_ros.transport.dds.probe")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("echo")
    e.add_argument("topic")
    e.add_argument("--count", type=int, default=1)
    e.add_argument("--timeout", type=float, default=10.0)
    g = sub.add_parser("graph")
    g.add_argument("--settle", type=float, default=2.0)
    args = ap.parse_args(argv)
    if args.cmd == "echo":
        for d in echo(args.topic, args.count, args.timeout):
            print(json.dumps(d))
    else:
        print(json.dumps(graph(args.settle)["nodes"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
