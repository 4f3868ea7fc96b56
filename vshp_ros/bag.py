"""rosbag2 bags (docs/architecture.md §6): version 9, MCAP storage, written with `rosbags`.

Every connection carries what `ros2 bag record` of ROS 2 Jazzy writes: the offered QoS
profiles, the message definition (the .msg text of the type followed by those of its
dependencies, `MSG: pkg/Type` sections, as rosbag2's local message definition source does)
and the RIHS01 type hash. So `ros2 bag info` and `ros2 bag play` work on a Jazzy machine where
vshp_msgs is built, and Foxglove or PlotJuggler decode the data from the embedded schemas.

`read_messages()` decodes with a typestore built only from the definitions in the bag, so a
bag stays readable when msg_defs/ changes.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from . import messages as m

VERSION = 9
STORAGE = "mcap"
SEPARATOR = "=" * 80

#: rmw's RMW_DURATION_INFINITE, which rosbag2 writes for an unset deadline, lifespan or lease
INFINITE = QosTime(9223372036, 854775807)


@dataclass(frozen=True)
class QosSettings:
    """One of the project's QoS profiles (docs/architecture.md §5), transport-neutral."""

    reliable: bool
    transient_local: bool
    depth: int

    def rosbags(self) -> Qos:
        """The profile as rosbags writes it into offered_qos_profiles."""
        return Qos(QosHistory.KEEP_LAST, self.depth,
                   QosReliability.RELIABLE if self.reliable else QosReliability.BEST_EFFORT,
                   QosDurability.TRANSIENT_LOCAL if self.transient_local else QosDurability.VOLATILE,
                   INFINITE, INFINITE, QosLiveliness.AUTOMATIC, INFINITE, False)


#: the QoS names of nodes/base.Port (data topics, /clock, latched sporadic topics such as the
#: events, which keep 10 so a burst of events reaches late joiners whole) and ROS 2's discovery
#: topic; every transport takes its profiles from here
QOS_PROFILES: dict[str, QosSettings] = {
    "data": QosSettings(reliable=True, transient_local=False, depth=10),
    "clock": QosSettings(reliable=False, transient_local=False, depth=1),
    "latched": QosSettings(reliable=True, transient_local=True, depth=10),
    "discovery": QosSettings(reliable=True, transient_local=True, depth=1),
}

QosLike = str | QosSettings | Qos


class BagError(ValueError):
    """A path that is not a readable rosbag2 bag, or a misuse of the writer."""


def _qos(value: QosLike) -> Qos:
    if isinstance(value, Qos):
        return value
    if isinstance(value, QosSettings):
        return value.rosbags()
    if value not in QOS_PROFILES:
        raise BagError(f"unknown QoS profile '{value}'; known: {', '.join(QOS_PROFILES)}")
    return QOS_PROFILES[value].rosbags()


def message_definition(typename: str, store: Typestore | None = None) -> tuple[str, str]:
    """(msgdef, RIHS01 hash) of a type, in rosbag2's `ros2msg` schema encoding. For vshp_msgs
    types the type's own section is its .msg file verbatim (comments with units included)."""
    store = store or m.typestore()
    if typename not in store.types:
        raise BagError(f"unknown message type '{typename}'")
    text, _ = store.generate_msgdef(typename, ros_version=2)
    own = m.msg_definitions().get(typename)
    if own is not None:
        _, sep, deps = text.partition(SEPARATOR + "\n")
        text = own.rstrip("\n") + "\n" + (sep + deps if sep else "")
    return text, store.hash_rihs01(typename)


def stamp_from_cdr(data: bytes | memoryview) -> int:
    """Header stamp (ns) of a serialized message whose first field is a builtin_interfaces/Time
    (std_msgs/Header first, or rosgraph_msgs/Clock), without decoding the rest."""
    raw = bytes(data[:12])
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError("not a CDR message with a leading time stamp")
    order = "little" if raw[1] == 1 else "big"
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nanosec = int.from_bytes(raw[8:12], order)
    return sec * 1_000_000_000 + nanosec


def _mcap_storage_with_type_hash() -> type | None:
    """rosbags' MCAP writer, also writing the channel metadata key `topic_type_hash` that
    rosbag2 (Jazzy) writes; None if this rosbags version is laid out differently."""
    try:
        from rosbags.rosbag2 import storage_mcap as sm

        base, channel, write_string, write_channel = sm.McapWriter, sm.Channel, sm.write_string, sm.write_channel
    except (ImportError, AttributeError):
        return None

    class McapWriterWithHash(base):  # type: ignore[misc, valid-type]
        def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
            meta = BytesIO()
            write_string(meta, "offered_qos_profiles")
            write_string(meta, offered_qos_profiles)
            write_string(meta, "topic_type_hash")
            write_string(meta, connection.digest)
            self.channels.append(channel(connection.id, connection.msgtype, connection.topic,
                                         connection.ext.serialization_format, meta.getvalue()))
            self.channel_stats[connection.id] = 0
            write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    return McapWriterWithHash


_MCAP_STORAGE = _mcap_storage_with_type_hash()


class _Rosbag2Writer(Writer):
    if _MCAP_STORAGE is not None:
        STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _MCAP_STORAGE}


class BagWriter:
    """Writes a rosbag2 bag (version 9, MCAP) of the given topics.

    `topics` is a list of (topic, ROS type name, QoS) with QoS "data", "clock" or "latched"
    (or a QosSettings). Thread-safe: recorders may write from several callback threads.
    """

    def __init__(self, path: Path | str, topics: Sequence[tuple[str, str, QosLike]] = (),
                 custom_data: Mapping[str, str] | None = None):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a bag is never overwritten")
        self._writer = _Rosbag2Writer(self.path, version=VERSION, storage_plugin=StoragePlugin.MCAP)
        for key, value in {"vshp_ros.writer": "vshp_ros.bag", **(custom_data or {})}.items():
            self._writer.set_custom_data(key, str(value))
        self._lock = threading.Lock()
        self._connections: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        self._writer.open()
        self._open = True
        try:
            for topic, typename, qos in topics:
                self.add_topic(topic, typename, qos)
        except BaseException:
            self.abort()
            raise

    def add_topic(self, topic: str, typename: str, qos: QosLike = "data") -> None:
        """Declare one more topic (also after messages were written)."""
        with self._lock:
            self._check_open()
            if topic in self._connections:
                known = self._connections[topic].msgtype
                if known != typename:
                    raise BagError(f"{topic} is already in the bag with type {known}, not {typename}")
                return
            msgdef, rihs01 = message_definition(typename)
            self._connections[topic] = self._writer.add_connection(
                topic, typename, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=[_qos(qos)])
            self.counts[topic] = 0

    @property
    def topics(self) -> dict[str, str]:
        return {t: c.msgtype for t, c in self._connections.items()}

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message received or published at `timestamp_ns`."""
        with self._lock:
            self._check_open()
            conn = self._connections.get(topic)
            if conn is None:
                raise BagError(f"{topic} is not a topic of this bag; declare it first ({', '.join(self._connections)})")
            self._writer.write(conn, int(timestamp_ns), bytes(data))
            self.counts[topic] += 1

    def write_message(self, topic: str, msg: Any, timestamp_ns: int | None = None) -> None:
        """Serialize a message of messages.py and write it, by default at its header stamp."""
        self.write(topic, m.stamp_ns(msg) if timestamp_ns is None else timestamp_ns, m.serialize(msg))

    def flush(self) -> None:
        """Close the pending MCAP chunk and push bag.mcap to the OS, so a recorder killed
        now (SIGKILL) leaves every message written so far in complete chunks on disk; a bag
        without metadata.yaml is then recovered with `vshp bag-info --recover` or `ros2 bag
        reindex` (README)."""
        with self._lock:
            if not self._open:
                return
            storage = getattr(self._writer, "storage", None)
            chunk = getattr(storage, "chunk", None)
            # only a chunk that holds messages: one of channel records alone gets no message
            # index, and rosbag2's MCAP reader then refuses the whole bag ("cannot read MCAP in
            # time order with no message indexes"), so `ros2 bag play` plays nothing
            if chunk is not None and any(chunk.msgs.values()) and hasattr(storage, "close_chunk"):
                storage.close_chunk()
            bio = getattr(storage, "bio", None)
            if bio is not None:
                bio.flush()

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml; safe to call twice."""
        with self._lock:
            if self._open:
                self._open = False
                self._writer.close()

    def abort(self) -> None:
        with self._lock:
            if self._open:
                self._open = False
                self._writer.abort()

    def _check_open(self) -> None:
        if not self._open:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # A bag that was being written when something failed is still worth keeping.
        self.close()


# -- reading ---------------------------------------------------------------------------------
def _open_reader(path: Path | str) -> Reader:
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag folder")
    if not path.is_dir():
        raise BagError(f"{path} is not a rosbag2 bag: a bag is a folder holding metadata.yaml")
    if not (path / "metadata.yaml").exists():
        hint = (" (an .mcap file without metadata.yaml: the recording was not closed; recover it with "
                f"`vshp bag-info --recover {path}` or see README 'Faults and isolation')") \
            if any(path.glob("*.mcap")) else ""
        raise BagError(f"{path} is not a rosbag2 bag: no metadata.yaml{hint}")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises its own ReaderError and lower-level ones
        raise BagError(f"{path} is not a readable rosbag2 bag: {err}") from None
    return reader


def typestore_from_bag(connections: Sequence[Connection]) -> Typestore:
    """A typestore holding only the types defined by the bag's embedded message definitions."""
    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    for conn in connections:
        if conn.msgdef.data:
            types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
    store.register(types)
    return store


def read_messages(path: Path | str, topics: Sequence[str] | None = None,
                  namespace: str | None = None) -> Iterator[tuple[str, Any]]:
    """(topic, message) of every message in the bag in timestamp order, decoded with the
    definitions the bag embeds; with `namespace`, topics under /NS are given by their
    canonical /vshp names (nodes.base.canonical_topic), and `topics` are canonical too."""
    if namespace is not None:
        from .nodes.base import canonical_topic, topic_name

        wire = None if topics is None else [topic_name(t, namespace) for t in topics]
        for topic, msg in read_messages(path, wire):
            yield canonical_topic(topic, namespace), msg
        return
    reader = _open_reader(path)
    try:
        missing = [c.topic for c in reader.connections if not c.msgdef.data]
        if missing:
            raise BagError(f"{path}: no message definition embedded for {', '.join(missing)}")
        store = typestore_from_bag(reader.connections)
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:  # rosbags reads every connection when given none
            return
        for conn, _, data in reader.messages(connections=conns):
            yield conn.topic, store.deserialize_cdr(data, conn.msgtype)
    finally:
        reader.close()


def _qos_text(profiles: Sequence[Qos]) -> str:
    out = []
    for q in profiles:
        text = f"{q.reliability.name.lower()}, {q.durability.name.lower()}, {q.history.name.lower()}"
        if q.history == QosHistory.KEEP_LAST:
            text += f" {q.depth}"
        out.append(text)
    return "; ".join(out) or "-"


def _fmt_time(ns: int) -> str:
    when = datetime.fromtimestamp(ns // 1_000_000_000, tz=timezone.utc)
    return f"{when:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000:09d} ({ns / 1e9:.9f})"


def _metadata(path: Path) -> dict[str, Any]:
    data = yaml.safe_load((path / "metadata.yaml").read_text())
    return data["rosbag2_bagfile_information"]


def info(path: Path | str) -> str:
    """A summary like `ros2 bag info`: files, storage, version, duration, start and end, and
    the message count, type and offered QoS of every topic."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        meta = _metadata(path)
        files = [path / Path(f).name for f in meta["relative_file_paths"]]
        count = int(meta["message_count"])
        start = int(meta["starting_time"]["nanoseconds_since_epoch"]) if count else 0
        end = start + int(meta["duration"]["nanoseconds"]) if count else 0
        lines = [
            f"Files:             {', '.join(f.name for f in files)}",
            f"Bag size:          {sum(f.stat().st_size for f in files) / 1024:.1f} KiB",
            f"Storage id:        {meta['storage_identifier']}",
            f"Version:           {meta['version']}",
            f"ROS Distro:        {meta.get('ros_distro') or '-'}",
            f"Duration:          {(end - start) / 1e9:.9f}s",
            f"Start:             {_fmt_time(start)}",
            f"End:               {_fmt_time(end)}",
            f"Messages:          {count}",
        ]
        conns = sorted(reader.connections, key=lambda c: c.topic)
        width = max((len(c.topic) for c in conns), default=0)
        twidth = max((len(c.msgtype) for c in conns), default=0)
        for i, c in enumerate(conns):
            label = "Topic information: " if i == 0 else " " * 19
            qos = _qos_text(getattr(c.ext, "offered_qos_profiles", ()))
            lines.append(f"{label}Topic: {c.topic:{width}s} | Type: {c.msgtype:{twidth}s} | "
                         f"Count: {c.msgcount:6d} | Serialization Format: {c.ext.serialization_format} | "
                         f"QoS: {qos}")
        return "\n".join(lines)
    finally:
        reader.close()


def message_counts(path: Path | str) -> dict[str, int]:
    """Messages per topic, from the bag's metadata."""
    reader = _open_reader(path)
    try:
        return {c.topic: c.msgcount for c in reader.connections}
    finally:
        reader.close()


# -- recovery --------------------------------------------------------------------------------
def _u(data: bytes, pos: int, n: int) -> tuple[int, int]:
    return int.from_bytes(data[pos:pos + n], "little"), pos + n


def _s(data: bytes, pos: int) -> tuple[str, int]:
    n, pos = _u(data, pos, 4)
    return data[pos:pos + n].decode(errors="replace"), pos + n


def _scan_mcap(data: bytes) -> tuple[dict[int, tuple[str, str, str]], list[tuple[int, int, bytes]], str]:
    """Every complete record of an MCAP file, also one that was never finished (no summary,
    no footer: its writer was killed): channels {id: (topic, type, offered QoS YAML)},
    messages [(channel id, log time, data)], and why the scan stopped."""
    if data[:8] != b"\x89MCAP0\r\n":
        raise BagError("not an MCAP file (bad magic)")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    messages: list[tuple[int, int, bytes]] = []

    def records(buf: bytes, pos: int, end: int, top: bool) -> str:
        while pos + 9 <= end:
            op = buf[pos]
            length, body = _u(buf, pos + 1, 8)
            if body + length > end:
                return "a record cut off at the end (the writer was killed there)"
            rec = buf[body:body + length]
            if op == 0x03:  # schema
                sid, p = _u(rec, 0, 2)
                schemas[sid], p = _s(rec, p)
            elif op == 0x04:  # channel
                cid, p = _u(rec, 0, 2)
                sid, p = _u(rec, p, 2)
                topic, p = _s(rec, p)
                _enc, p = _s(rec, p)
                mlen, p = _u(rec, p, 4)
                meta, q = {}, p
                while q < p + mlen:
                    k, q = _s(rec, q)
                    meta[k], q = _s(rec, q)
                channels[cid] = (topic, schemas.get(sid, ""), meta.get("offered_qos_profiles", ""))
            elif op == 0x05:  # message
                cid, _ = _u(rec, 0, 2)
                log_time, _ = _u(rec, 6, 8)
                messages.append((cid, log_time, rec[22:]))
            elif op == 0x06 and top:  # chunk
                p = 8 + 8 + 8 + 4
                compression, p = _s(rec, p)
                size, p = _u(rec, p, 8)
                inner = rec[p:p + size]
                if compression:  # the project's bags are uncompressed
                    raise BagError(f"MCAP chunk compression '{compression}' is not supported here")
                records(inner, 0, len(inner), False)
            elif op == 0x02 and top:  # footer
                return "complete"
            pos = body + length
        return "complete" if pos == end else "a record cut off at the end (the writer was killed there)"

    return channels, messages, records(data, 8, len(data), True)


def _qos_name(offered: str) -> QosLike:
    """The project profile of an offered_qos_profiles YAML (data if it cannot tell)."""
    try:
        q = (yaml.safe_load(offered) or [{}])[0]
    except yaml.YAMLError:
        return "data"
    rel, dur = str(q.get("reliability", "")), str(q.get("durability", ""))
    if rel in ("2", "best_effort"):
        return "clock"
    if dur in ("1", "transient_local"):
        return "latched"
    return "data"


def recover(path: Path | str) -> str:
    """Make a readable bag of a bag folder whose recording was not closed (metadata.yaml
    missing, MCAP without its summary, as a killed recorder leaves it): every message in
    a complete record is written to a new, closed bag at `path`; the unclosed original is
    kept beside it as `<path>.unclosed/`. Returns a one-line report."""
    path = Path(path)
    if (path / "metadata.yaml").exists():
        raise BagError(f"{path} has its metadata.yaml: nothing to recover")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: no .mcap file to recover")
    data = b"".join(f.read_bytes() for f in files[:1])
    channels, messages, why = _scan_mcap(data)
    kept = path.with_name(path.name + ".unclosed")
    if kept.exists():
        raise BagError(f"{kept} exists already; move it away first")
    path.rename(kept)
    writer = BagWriter(path, [(t, typ, _qos_name(q)) for t, typ, q in channels.values()],
                       custom_data={"vshp_ros.recovered_from": str(kept / files[0].name)})
    with writer:
        for cid, stamp, payload in sorted(messages, key=lambda x: x[1]):
            if cid in channels:
                writer.write(channels[cid][0], stamp, payload)
    return (f"recovered {len(messages)} messages on {len(channels)} topics into {path} "
            f"(scan: {why}); the unclosed original is kept in {kept}")
