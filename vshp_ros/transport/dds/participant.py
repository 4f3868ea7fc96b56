"""A Cyclone DDS participant that looks like a ROS 2 Jazzy node on the wire (docs/architecture.md §5).

USER_DATA `enclave=/;` on the participant and `typehash=RIHS01_<hex>;` on every endpoint,
`rt/` topic names and `pkg::msg::dds_::T_` type names, `vshp_run=<run id>;` appended to
both USER_DATA of a participant that belongs to a run (the trust rule of
transport/schedule.py: a reader asks which run a sample's writer announced, `writer_run`),
explicit QoS on every reader and writer,
ROS_DOMAIN_ID as the DDS domain, and the node's entry (with its reader and writer GIDs) on
`ros_discovery_info` so `ros2 node list` shows it. Readers and writers carry raw CDR bytes:
rosbags serializes and deserializes (test_dds_wire proves the bytes equal the IdlStruct's).
"""

from __future__ import annotations

import os
import time
from typing import Any

# Private cyclonedds-python APIs, tested with cyclonedds 11.0.1 (setup.py caps the major
# version at 11): `_clayer.ddspy_take` / `ddspy_write` move raw CDR bytes (rosbags serialises,
# so a sample is never decoded twice), and `Entity._entities` is the registry that close()
# must empty before deleting the participant, or cyclonedds deletes its children a second
# time at exit. test_dds_wire and test_dds_lifecycle fail if either changes.
from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.core import Entity, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ... import messages as m
from ..schedule import run_of_user_data, run_user_data
from . import qos as q
from .idl import idl_class
from .names import DISCOVERY_TOPIC, DISCOVERY_TYPE, dds_topic

ANY_STATE = SampleState.Any | ViewState.Any | InstanceState.Any
#: ROS 2's range of usable domain ids (ports must stay below 65535)
DOMAIN_MAX = 232


def domain_id_from_env(env: dict[str, str] | None = None) -> int:
    """ROS_DOMAIN_ID as rmw uses it (0 when unset); a bad value is an error that names it."""
    text = (env if env is not None else os.environ).get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID='{text}' is not an integer") from None
    if not 0 <= value <= DOMAIN_MAX:
        raise ValueError(f"ROS_DOMAIN_ID={value} is outside 0..{DOMAIN_MAX}")
    return value


def type_hash(ros_type: str) -> str:
    return m.typestore().hash_rihs01(ros_type)


def endpoint_user_data(ros_type: str, run_id: str | None = None) -> bytes:
    run = run_user_data(run_id) if run_id is not None else ""
    return f"typehash={type_hash(ros_type)};{run}".encode()


def gid(entity: Entity) -> bytes:
    """The 16 bytes of an entity's DDS GUID, as rmw_dds_common's Gid carries them."""
    return entity.get_guid().bytes


def pad4(data: bytes) -> bytes:
    """CDR payloads go out padded to a multiple of 4, as cyclonedds-python pads them."""
    rem = len(data) & 3
    return data + b"\0" * (4 - rem) if rem else data


def _run_of_endpoint(ep: Any) -> str | None:
    try:
        return run_of_user_data(ep.qos[Policy.Userdata].data)
    except (KeyError, AttributeError, TypeError):
        return None


def _matched_handles(getter: Any) -> list[int]:
    """cyclonedds-python's get_matched_publications/subscriptions: it sizes its buffer with
    one call and fills it with a second, and raises IndexError when an endpoint matched in
    between (seen with two runs on one domain, many endpoints matching at once): ask again."""
    for _ in range(20):
        try:
            return getter()
        except IndexError:
            time.sleep(0.001)
    return getter()


def _handle(h: int) -> int:
    """An instance handle as SampleInfo gives it (unsigned 64 bits): cyclonedds-python hands out
    the same handle signed from get_matched_publications, unsigned in SampleInfo."""
    return h & 0xFFFF_FFFF_FFFF_FFFF


_GONE = object()  # a matched endpoint whose data DDS no longer has


def _matched_runs(handles: list[int], lookup: Any, cache: dict[int, str | None],
                  guids: dict[int, str] | None = None) -> list[tuple[int, Any]]:
    """(instance handle, the run id it announces, or _GONE) of each matched endpoint; the
    runs (and GUIDs) are looked up once per endpoint and kept in `cache` (and `guids`). An
    endpoint that announced no run is looked up again on every call while it stays matched,
    so that a run seen late (USER_DATA missing from the first lookup) replaces the None a
    sample's lookup may have cached: a writer of the run, once known, stays known after it
    leaves (test_dds_writers)."""
    out: list[tuple[int, Any]] = []
    for h in map(_handle, handles):
        if cache.get(h) is None:
            try:
                ep = lookup(h)
            except Exception:
                ep = None
            if ep is None:
                out.append((h, cache.get(h, _GONE)))
                continue
            cache[h] = _run_of_endpoint(ep)
            if guids is not None:
                guids[h] = str(ep.key)
        out.append((h, cache[h]))
    return out


def _in_run(run: Any, run_id: str | None) -> bool:
    """Whether an endpoint of `run` counts for run `run_id`: every one (a gone one too) for a
    node outside a launched run, which trusts its domain (schedule.trusted_run)."""
    return not run_id or (run is not _GONE and run == run_id)


class RawWriter:
    """A writer of one ROS topic that sends CDR bytes (or a rosbags message)."""

    def __init__(self, participant: RosParticipant, ros_topic: str, ros_type: str, profile: str,
                 keep_all: bool = False, blocking_s: float | None = None, reliable: bool | None = None):
        self.ros_topic, self.ros_type, self.profile = ros_topic, ros_type, profile
        topic = participant.topic(ros_topic, ros_type)
        self.entity = DataWriter(participant.dp, topic,
                                 q.writer_qos(profile, endpoint_user_data(ros_type, participant.run_id),
                                              keep_all=keep_all, blocking_s=blocking_s, reliable=reliable))
        self._ref = self.entity._ref
        self.sent = 0
        self.run_id = participant.run_id
        self._peer_runs: dict[int, str | None] = {}

    def write_cdr(self, data: bytes) -> None:
        ret = ddspy_write(self._ref, pad4(data))
        if ret < 0:
            raise RuntimeError(f"DDS write on {self.ros_topic} failed (code {ret})")
        self.sent += 1

    def publish(self, msg: Any) -> bytes:
        data = m.serialize(msg)
        self.write_cdr(data)
        return data

    def matched(self) -> int:
        """Matched readers of this writer's own run (all of them outside a run)."""
        if self.run_id is None:
            return self.entity.get_publication_matched_status().current_count
        runs = _matched_runs(_matched_handles(self.entity.get_matched_subscriptions),
                             self.entity.get_matched_subscription_data, self._peer_runs)
        return sum(_in_run(run, self.run_id) for _, run in runs)

    def wait_for_acks(self, timeout_s: float) -> bool:
        return self.entity.wait_for_acks(int(timeout_s * 1e9))


class RawReader:
    """A reader of one ROS topic that hands out (CDR bytes, SampleInfo)."""

    def __init__(self, participant: RosParticipant, ros_topic: str, ros_type: str, profile: str,
                 depth: int | None = None, keep_all: bool = False, reliable: bool | None = None):
        self.ros_topic, self.ros_type, self.profile = ros_topic, ros_type, profile
        topic = participant.topic(ros_topic, ros_type)
        self._writer_runs: dict[int, str | None] = {}  # publication handle -> announced run id
        self.writer_guids: dict[int, str] = {}
        self.run_id = participant.run_id
        # every writer is remembered once seen matched (matched(), which discovery calls until
        # all the run's producers are in, and the first sample), and kept for the whole run: a
        # writer of the run that has already left (a node done with its last tick) stays
        # trusted for the samples it wrote (issue 17: "writer unknown" setpoints of a short run).
        # (No DDS listener: a Python callback on a DDS receive thread can deadlock on the GIL.)
        self.entity = DataReader(participant.dp, topic,
                                 q.reader_qos(profile, endpoint_user_data(ros_type, participant.run_id),
                                              depth, keep_all, reliable))
        self._ref = self.entity._ref
        self.condition = ReadCondition(self.entity, ANY_STATE)

    def _remember(self, handle: int, reader: Any) -> str | None:
        handle = _handle(handle)
        if handle in self._writer_runs:
            return self._writer_runs[handle]
        try:
            ep = reader.get_matched_publication_data(handle)
        except Exception:  # gone again, or the query raced a match (see _matched_handles)
            ep = None
        if ep is None:
            return None
        run = _run_of_endpoint(ep)
        self.writer_guids[handle] = str(ep.key)
        self._writer_runs[handle] = run
        return run

    def writer_run(self, info: Any) -> str | None:
        """The run id the writer of a sample announced in its USER_DATA (None: none, or a
        writer never seen matched). Known from its match on, for the whole run."""
        handle = _handle(info.publication_handle)
        if handle in self._writer_runs:
            return self._writer_runs[handle]
        return self._remember(handle, self.entity)

    def take_cdr(self, n: int = 256) -> list[tuple[bytes, Any]]:
        """Every valid sample waiting (up to n per call), oldest first."""
        out: list[tuple[bytes, Any]] = []
        while True:
            ret = ddspy_take(self._ref, ANY_STATE, n)
            if isinstance(ret, int):
                raise RuntimeError(f"DDS take on {self.ros_topic} failed (code {ret})")
            out.extend((data, info) for data, info in ret if info.valid_data)
            if len(ret) < n:
                return out

    def take(self) -> list[Any]:
        return [m.deserialize(data, self.ros_type) for data, _ in self.take_cdr()]

    def matched(self) -> int:
        """Matched writers of this reader's own run (all of them outside a run)."""
        if self.run_id is None:
            return self.entity.get_subscription_matched_status().current_count
        return sum(_in_run(run, self.run_id) for _, run in self._matched_runs())

    def run_writers(self) -> set[str]:
        """The GUIDs of the writers matched now that announce this reader's run."""
        return {self.writer_guids[h] for h, run in self._matched_runs()
                if run is not _GONE and h in self.writer_guids and _in_run(run, self.run_id)}

    def _matched_runs(self) -> list[tuple[int, Any]]:
        return _matched_runs(_matched_handles(self.entity.get_matched_publications),
                             self.entity.get_matched_publication_data, self._writer_runs, self.writer_guids)


class RosParticipant:
    """One DDS participant holding one ROS node (`namespace`/`name`) and its endpoints."""

    def __init__(self, name: str | None, namespace: str = "/", domain_id: int | None = None,
                 run_id: str | None = None):
        self.name, self.namespace, self.run_id = name, namespace, run_id
        self.domain_id = domain_id_from_env() if domain_id is None else domain_id
        run = run_user_data(run_id) if run_id is not None else ""
        self.dp = DomainParticipant(self.domain_id, qos=Qos(Policy.Userdata(data=f"enclave=/;{run}".encode())))
        self._topics: dict[str, Topic] = {}
        self.writers: list[RawWriter] = []
        self.readers: list[RawReader] = []
        self._discovery: RawWriter | None = None
        self.waitset = WaitSet(self.dp)
        self.closed = False

    def topic(self, ros_topic: str, ros_type: str) -> Topic:
        if ros_topic not in self._topics:
            name = ros_topic if ros_topic == DISCOVERY_TOPIC else dds_topic(ros_topic)
            self._topics[ros_topic] = Topic(self.dp, name, idl_class(ros_type))
        return self._topics[ros_topic]

    def writer(self, ros_topic: str, ros_type: str, profile: str = "data", keep_all: bool = False,
               blocking_s: float | None = None, reliable: bool | None = None) -> RawWriter:
        """`keep_all`: a writer that waits (up to `blocking_s`) for slow reliable readers
        instead of overwriting what they have not acknowledged; `reliable` overrides the
        profile's reliability."""
        w = RawWriter(self, ros_topic, ros_type, profile, keep_all, blocking_s, reliable)
        self.writers.append(w)
        return w

    def reader(self, ros_topic: str, ros_type: str, profile: str = "data", depth: int | None = None,
               keep_all: bool = False, wait: bool = True, reliable: bool | None = None) -> RawReader:
        r = RawReader(self, ros_topic, ros_type, profile, depth, keep_all, reliable)
        self.readers.append(r)
        if wait:
            self.waitset.attach(r.condition)
        return r

    def wait(self, timeout_s: float) -> int:
        """Block until a sample is waiting on an attached reader (or the timeout)."""
        return self.waitset.wait(max(0, int(timeout_s * 1e9)))

    # -- ROS 2 graph ------------------------------------------------------------------------
    def entities_info(self) -> Any:
        """This participant's rmw_dds_common/msg/ParticipantEntitiesInfo."""
        Gid = m.msg_class("rmw_dds_common/msg/Gid")
        Node = m.msg_class("rmw_dds_common/msg/NodeEntitiesInfo")
        import numpy as np

        def g(entity: Entity) -> Any:
            return Gid(data=np.frombuffer(gid(entity), dtype=np.uint8).copy())

        nodes = []
        if self.name is not None:
            nodes.append(Node(node_namespace=self.namespace, node_name=self.name,
                              reader_gid_seq=[g(r.entity) for r in self.readers],
                              writer_gid_seq=[g(w.entity) for w in self.writers]))
        return m.msg_class(DISCOVERY_TYPE)(gid=g(self.dp), node_entities_info_seq=nodes)

    def announce(self) -> None:
        """Publish (again) this node on ros_discovery_info, after its endpoints exist."""
        if self._discovery is None:  # not in self.writers: rmw lists no graph endpoints either
            self._discovery = RawWriter(self, DISCOVERY_TOPIC, DISCOVERY_TYPE, "discovery")
        self._discovery.publish(self.entities_info())

    def wait_matched(self, expected: dict[Any, int], timeout_s: float) -> list[str]:
        """Wait until each endpoint in `expected` has matched at least that many peers; the
        names of those still short after `timeout_s` (an empty list: all matched)."""
        deadline = time.monotonic() + timeout_s
        while True:
            short = [f"{ep.ros_topic} ({'writer' if isinstance(ep, RawWriter) else 'reader'}: "
                     f"{ep.matched()}/{n})" for ep, n in expected.items() if ep.matched() < n]
            if not short or time.monotonic() >= deadline:
                return short
            time.sleep(0.01)

    def close(self) -> None:
        """Delete the participant (and all its entities) now, so the ROS 2 graph drops this
        node at once instead of after the lease (about 10 s)."""
        if self.closed:
            return
        self.closed = True
        children = [r.entity for r in self.readers] + [w.entity for w in self.writers]
        children += [r.condition for r in self.readers] + [self.waitset]
        if self._discovery is not None:
            children.append(self._discovery.entity)
        for child in children + list(self._topics.values()):
            Entity._entities.pop(child._ref, None)
        ref = self.dp._ref
        Entity._entities.pop(ref, None)
        self.dp._delete(ref)
