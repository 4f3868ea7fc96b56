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

import contextlib
import errno
import os
import shutil
import struct
import threading
import zlib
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
from .config import load_yaml
from .diskspace import device_of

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
        """Finish the MCAP file and write metadata.yaml; safe to call twice. On a full disk
        (OSError) the file is let go unfinished, as far as it got (`vshp bag-info --recover`
        makes it readable where there is room), and the error raised."""
        with self._lock:
            if self._open:
                self._open = False
                try:
                    self._writer.close()
                except OSError:
                    self._let_go()
                    raise

    def abort(self) -> None:
        """Let the file go without its summary (also when the disk is full)."""
        with self._lock:
            if self._open:
                self._open = False
                try:
                    self._writer.abort()
                except OSError:
                    self._let_go()

    def _let_go(self) -> None:
        """Close the MCAP file's handle, whatever its buffer can still write."""
        bio = getattr(getattr(self._writer, "storage", None), "bio", None)
        if bio is not None:
            with contextlib.suppress(OSError, ValueError):
                bio.close()
            raw = getattr(bio, "raw", None)
            with contextlib.suppress(OSError, ValueError, AttributeError):
                raw.close()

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
    for file in _bag_files(path):
        try:
            scan = scan_mcap(file)
        except OSError as err:
            raise BagError(f"{path}: {file.name} cannot be read: {err.strerror or err}") from None
        if not scan.intact:
            raise BagError(f"{path}: {file.name} is {'damaged' if scan.closed or scan.stop else 'not closed'}"
                           f" ({scan.why()}); `vshp bag-info --recover {path}` keeps every message before that")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises its own ReaderError and lower-level ones
        raise BagError(f"{path} is not a readable rosbag2 bag: {_one_line(err)}") from None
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
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:  # rosbags reads every connection when given none
            return
        missing = [c.topic for c in conns if not c.msgdef.data]
        if missing:
            raise BagError(f"{path}: no message definition embedded for {', '.join(missing)}")
        try:
            store = typestore_from_bag(conns)
        except Exception as err:  # a damaged definition: rosbags' parser raises its own errors
            raise BagError(f"{path}: an embedded message definition does not parse: {_one_line(err)}") from None
        messages = reader.messages(connections=conns)
        while True:
            try:
                conn, _, data = next(messages)
                msg = store.deserialize_cdr(data, conn.msgtype)
            except StopIteration:
                return
            except Exception as err:  # a damaged chunk or message that the scan could not see
                raise BagError(f"{path}: a damaged message: {_one_line(err)}") from None
            yield conn.topic, msg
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


def _one_line(err: BaseException, limit: int = 200) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[:limit] + "..."


def _metadata(path: Path) -> dict[str, Any]:
    """metadata.yaml's rosbag2_bagfile_information, bounded in size and checked in shape."""
    file = path / "metadata.yaml"
    try:
        if file.stat().st_size > MAX_METADATA_BYTES:
            raise BagError(f"{file}: {file.stat().st_size} bytes, larger than a bag's metadata can be")
        data = load_yaml(file.read_text(errors="replace"))  # the package's YAML limits: no aliases, depth
        meta = data["rosbag2_bagfile_information"]
        files = meta["relative_file_paths"]
        if not isinstance(meta, dict) or not isinstance(files, list) or not all(isinstance(f, str) for f in files):
            raise TypeError("relative_file_paths is not a list of names")
    except BagError:
        raise
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, RecursionError) as err:
        raise BagError(f"{path} is not a readable rosbag2 bag: metadata.yaml: {_one_line(err)}") from None
    return meta


def _bag_files(path: Path) -> list[Path]:
    """The storage files metadata.yaml names, inside the bag folder."""
    files = [path / Path(f).name for f in _metadata(path)["relative_file_paths"]]
    for f in files:
        if not f.is_file():
            raise BagError(f"{path} is not a readable rosbag2 bag: metadata.yaml names {f.name}, which is not there")
    return files


def info(path: Path | str) -> str:
    """A summary like `ros2 bag info`: files, storage, version, duration, start and end, and
    the message count, type and offered QoS of every topic."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        meta = _metadata(path)
        files = _bag_files(path)
        try:
            count = int(meta["message_count"])
            start = int(meta["starting_time"]["nanoseconds_since_epoch"]) if count else 0
            end = start + int(meta["duration"]["nanoseconds"]) if count else 0
            _fmt_time(start), _fmt_time(end)
        except (KeyError, TypeError, ValueError, OverflowError, OSError) as err:
            raise BagError(f"{path} is not a readable rosbag2 bag: metadata.yaml: {_one_line(err)}") from None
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
        lines += _diagnostics_lines(path, conns)
        return "\n".join(lines)
    finally:
        reader.close()


def diagnostics_summary(path: Path | str) -> dict[str, dict[str, Any]]:
    """The bag's /diagnostics, per status (transport/diagnostics.summarize); {} if none."""
    from .transport.diagnostics import TOPIC, summarize

    return summarize(msg for _, msg in read_messages(path, [TOPIC]))


def _diagnostics_lines(path: Path, conns: Sequence[Any]) -> list[str]:
    from .transport.diagnostics import TOPIC, summary_lines

    if not any(c.topic == TOPIC and c.msgcount for c in conns):
        return []
    body = summary_lines(diagnostics_summary(path))
    return [("Diagnostics:       " if i == 0 else " " * 19) + line for i, line in enumerate(body)]


def custom_data(path: Path | str) -> dict[str, str]:
    """The bag's custom_data (metadata.yaml): what the writer noted, e.g. vshp_ros.namespace."""
    data = _metadata(Path(path)).get("custom_data") or {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def message_counts(path: Path | str) -> dict[str, int]:
    """Messages per topic, from the bag's metadata."""
    reader = _open_reader(path)
    try:
        return {c.topic: c.msgcount for c in reader.connections}
    finally:
        reader.close()


# -- bounded MCAP scan ------------------------------------------------------------------------
# MCAP (https://mcap.dev/spec): magic, then records of (opcode u8, length u64, body). The scan
# below reads any file in bounded time and memory: every length is checked against what is
# left of the file (or of the record that holds it) before it is used, and the first record
# that does not fit ends the scan with a message naming it and its byte offset.
MAGIC = b"\x89MCAP0\r\n"
RECORD_NAMES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message",
                0x06: "chunk", 0x07: "message index", 0x08: "chunk index", 0x09: "attachment",
                0x0A: "attachment index", 0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata index",
                0x0E: "summary offset", 0x0F: "data end"}
_IN_CHUNK = (0x03, 0x04, 0x05)
#: a record the scan reads into memory (chunks, index and summary records) is never larger
#: than this: rosbags and rosbag2 write chunks of about 1 MiB
MAX_RECORD_BYTES = 64 << 20
#: metadata.yaml is a few KiB; a larger one is not a bag's
MAX_METADATA_BYTES = 16 << 20


class _NothingToRecover(Exception):
    pass


class _Damage(Exception):
    """A record that does not fit: ends the scan (message names the record and its offset)."""


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A compressed chunk's records, never more than `size` + 1 bytes of output."""
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # type: ignore[import-not-found]
            except ImportError:
                from backports import zstd  # type: ignore[import-not-found, no-redef]
            return zstd.ZstdDecompressor().decompress(data, max_length=size + 1)
        if compression == "lz4":
            import lz4.frame  # type: ignore[import-untyped]

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
            return out
    except ImportError:
        raise _Damage(f"compression '{compression}', whose library is not installed") from None
    except Exception as err:  # each library raises its own error for a damaged frame
        raise _Damage(f"its {compression} data does not decompress ({_one_line(err, 80)})") from None
    raise _Damage(f"compression '{compression}', which this scan does not read")


class _Fields:
    """The fields of one record body, each read only if it lies inside the body."""

    def __init__(self, buf: memoryview, what: str):
        self.buf, self.pos, self.what = buf, 0, what

    def u(self, n: int) -> int:
        end = self.pos + n
        if end > len(self.buf):
            raise _Damage(f"{self.what} ends inside a field")
        value = int.from_bytes(self.buf[self.pos:end], "little")
        self.pos = end
        return value

    def raw(self, len_bytes: int = 4) -> memoryview:
        n = self.u(len_bytes)
        end = self.pos + n
        if end > len(self.buf):
            raise _Damage(f"{self.what} has a field of {n} bytes where {len(self.buf) - self.pos} are left")
        value = self.buf[self.pos:end]
        self.pos = end
        return value

    def s(self) -> str:
        try:
            return bytes(self.raw()).decode()
        except UnicodeDecodeError:
            raise _Damage(f"{self.what} holds a string that is not UTF-8") from None

    def rest(self) -> memoryview:
        return self.buf[self.pos:]

    def done(self) -> None:
        if self.pos != len(self.buf):
            raise _Damage(f"{self.what} has {len(self.buf) - self.pos} bytes after its last field")


@dataclass
class McapScan:
    """What a bounded scan of one MCAP file found."""

    path: Path
    size: int
    schemas: dict[int, str]  # id -> type name
    channels: dict[int, tuple[str, str, str]]  # id -> (topic, type, offered QoS YAML)
    messages: int = 0  # messages in intact records (counted only when the chunks are read)
    closed: bool = False  # a footer and the closing magic, with a summary that fits the file
    stop: str | None = None  # why the scan ended before a closed file's end (None: it did not)
    good_bytes: int = 8  # the file up to the end of the last intact record

    @property
    def intact(self) -> bool:
        return self.closed and self.stop is None

    def why(self) -> str:
        return self.stop or ("complete" if self.closed else "complete records, no footer")


MessageSink = Any  # Callable[[int, int, bytes], None]: (channel id, log time ns, data)


def scan_mcap(path: Path | str, on_message: MessageSink | None = None,
              on_channel: Any = None) -> McapScan:
    """Walk an MCAP file record by record in bounded time and memory (never more than one
    chunk of MAX_RECORD_BYTES held), also one that was never finished (its writer was killed:
    no summary, no footer) or is damaged (bit flips, truncation, garbage): the scan ends at the
    first record that does not fit, with `stop` saying which and where. With `on_message`,
    every message in an intact chunk is handed over (chunk by chunk, after the chunk checked
    out), in file order; `on_channel(id, topic, type, qos)` is called for each new channel
    first. Raises BagError only for a file that is no MCAP at all."""
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(8) != MAGIC:
            raise BagError(f"{path}: not an MCAP file (bad magic)")
        scan = McapScan(path, size, {}, {})
        _Scanner(f, scan, on_message, on_channel).run()
    return scan


class _Scanner:
    def __init__(self, f: Any, scan: McapScan, on_message: MessageSink | None, on_channel: Any):
        self.f, self.scan = f, scan
        self.on_message, self.on_channel = on_message, on_channel
        self.tops: set[int] = set()  # offsets of the top-level records seen
        self.chunks: dict[int, tuple[int, int]] = {}  # offset -> (record length, records size)
        self.last_chunk_size: int | None = None

    def run(self) -> None:
        scan, f, pos = self.scan, self.f, 8
        while True:
            left = scan.size - pos
            if left == 0:  # every record whole, but no footer: an unclosed recording
                return
            if left < 9:
                scan.stop = f"a record cut off at byte {pos} ({left} bytes left; the writer stopped there)"
                return
            f.seek(pos)
            head = f.read(9)
            op, length = head[0], int.from_bytes(head[1:9], "little")
            name = RECORD_NAMES.get(op)
            if name is None:
                scan.stop = f"damaged record at byte {pos}: unknown record type 0x{op:02x}"
                return
            if length > left - 9:
                scan.stop = (f"a {name} record at byte {pos} claims {length} bytes where {left - 9} are left "
                             "(cut off or damaged there)")
                return
            try:
                end = self.record(op, name, pos, length)
            except _Damage as err:
                scan.stop = f"damaged {name} record at byte {pos}: {err}"
                return
            self.tops.add(pos)
            scan.good_bytes = pos + 9 + length
            if end:
                return
            pos += 9 + length

    def body(self, name: str, pos: int, length: int) -> memoryview:
        if length > MAX_RECORD_BYTES:
            raise _Damage(f"{length} bytes, more than any bag's {name} ({MAX_RECORD_BYTES >> 20} MiB)")
        data = self.f.read(length)
        if len(data) != length:  # the file shrank under us
            raise _Damage(f"only {len(data)} of its {length} bytes could be read")
        return memoryview(data)

    def record(self, op: int, name: str, pos: int, length: int) -> bool:
        """Check (and use) one top-level record; True if it ends the file (the footer)."""
        what = f"{name} of {length} bytes"
        if op in (0x09, 0x0A, 0x0C):  # attachments and metadata: not needed, skipped by length
            return False
        rec = _Fields(self.body(name, pos, length), what)
        if op == 0x01:
            rec.s()
            rec.s()
        elif op in (0x03, 0x04, 0x05):
            msg = self.small(op, rec)
            if msg is not None and self.on_message is not None:
                self.on_message(*msg)
        elif op == 0x06:
            self.chunk(pos, length, rec)
        elif op == 0x07:
            rec.u(2)
            entries = rec.raw(4)
            rec.done()
            if len(entries) % 16 or self.last_chunk_size is None:
                raise _Damage("entries do not follow a chunk" if self.last_chunk_size is None
                              else f"an entry list of {len(entries)} bytes (not a multiple of 16)")
            for _t, offset in struct.iter_unpack("<QQ", entries):
                if offset >= self.last_chunk_size:
                    raise _Damage(f"a message offset {offset} outside its chunk of {self.last_chunk_size} bytes")
        elif op == 0x08:
            rec.u(8)
            rec.u(8)
            start, clen = rec.u(8), rec.u(8)
            offsets = rec.raw(4)
            rec.u(8)
            compression = rec.s()
            rec.u(8)
            usize = rec.u(8)
            rec.done()
            if self.chunks.get(start, (None, None))[0] != clen or (not compression and self.chunks[start][1] != usize):
                raise _Damage(f"it points at byte {start}, where no chunk of {clen} bytes is")
            if len(offsets) % 10:
                raise _Damage("a message index list that is not a multiple of 10 bytes")
            for _cid, offset in struct.iter_unpack("<HQ", offsets):
                if offset not in self.tops:
                    raise _Damage(f"a message index offset {offset} where no record starts")
        elif op == 0x0B:
            for n in (8, 2, 4, 4, 4, 4, 8, 8):
                rec.u(n)
            counts = rec.raw(4)
            rec.done()
            if len(counts) % 10:
                raise _Damage("channel counts that are not a multiple of 10 bytes")
        elif op == 0x0D:
            offset = rec.u(8)
            rec.u(8)
            rec.s()
            rec.done()
            if offset not in self.tops:
                raise _Damage(f"it points at byte {offset}, where no record starts")
        elif op == 0x0E:
            rec.u(1)
            start, glen = rec.u(8), rec.u(8)
            rec.done()
            if start not in self.tops or start + glen > pos:
                raise _Damage(f"a group at byte {start} of {glen} bytes that is not in the summary")
        elif op == 0x0F:
            rec.u(4)
        elif op == 0x02:
            return self.footer(pos, length, rec)
        return False

    def small(self, op: int, rec: _Fields) -> tuple[int, int, bytes] | None:
        """A schema, channel or message record (top level or in a chunk)."""
        scan = self.scan
        if op == 0x03:
            sid = rec.u(2)
            scan.schemas[sid] = rec.s()
            rec.s()
            rec.raw(4)
            rec.done()
        elif op == 0x04:
            cid, sid = rec.u(2), rec.u(2)
            topic = rec.s()
            rec.s()
            meta_fields = _Fields(rec.raw(4), "channel metadata")
            rec.done()
            meta = {}
            while meta_fields.pos < len(meta_fields.buf):
                key = meta_fields.s()
                meta[key] = meta_fields.s()
            if sid and sid not in scan.schemas:
                raise _Damage(f"channel {cid} ({topic}) names schema {sid}, which the file has not defined")
            new = cid not in scan.channels
            scan.channels[cid] = (topic, scan.schemas.get(sid, ""), meta.get("offered_qos_profiles", ""))
            if new and self.on_channel is not None:
                self.on_channel(cid, *scan.channels[cid])
        else:
            cid = rec.u(2)
            rec.u(4)
            log_time = rec.u(8)
            rec.u(8)
            if cid not in scan.channels:
                raise _Damage(f"a message on channel {cid}, which the file has not defined")
            return cid, log_time, bytes(rec.rest())
        return None

    def chunk(self, pos: int, length: int, rec: _Fields) -> None:
        rec.u(8)
        rec.u(8)
        usize, crc = rec.u(8), rec.u(4)
        compression = rec.s()
        records = rec.raw(8)
        rec.done()
        if compression:  # the project's bags are uncompressed; `ros2 bag record` may compress
            if usize > MAX_RECORD_BYTES:
                raise _Damage(f"{usize} bytes of records, more than any bag's chunk ({MAX_RECORD_BYTES >> 20} MiB)")
            records = memoryview(_decompress(compression, bytes(records), usize))
        if usize != len(records):
            raise _Damage(f"it says {usize} bytes of records and holds {len(records)}")
        if crc and zlib.crc32(records) != crc:
            raise _Damage("its records fail the chunk's CRC")
        self.chunks[pos] = (length + 9, usize)
        self.last_chunk_size = usize
        if self.on_message is None and self.on_channel is None:
            return
        found: list[tuple[int, int, bytes]] = []
        p = 0
        while p < usize:
            if usize - p < 9:
                raise _Damage(f"a record cut off inside the chunk at +{p}")
            op, n = records[p], int.from_bytes(records[p + 1:p + 9], "little")
            if op not in _IN_CHUNK:
                raise _Damage(f"a record of type 0x{op:02x} inside it at +{p}")
            if n > usize - p - 9:
                raise _Damage(f"a {RECORD_NAMES[op]} at +{p} claims {n} bytes where {usize - p - 9} are left")
            msg = self.small(op, _Fields(records[p + 9:p + 9 + n], f"{RECORD_NAMES[op]} at +{p}"))
            if msg is not None:
                found.append(msg)
            p += 9 + n
        self.scan.messages += len(found)
        if self.on_message is not None:  # only a chunk that checked out whole
            for msg in found:
                self.on_message(*msg)

    def footer(self, pos: int, length: int, rec: _Fields) -> bool:
        summary_start, offsets_start, crc = rec.u(8), rec.u(8), rec.u(4)
        rec.done()
        end = pos + 9 + length
        self.f.seek(end)
        if end + len(MAGIC) != self.scan.size or self.f.read(len(MAGIC)) != MAGIC:
            raise _Damage("the file does not end with the closing magic right after it")
        for what, offset in (("summary", summary_start), ("summary offsets", offsets_start)):
            if offset and offset not in self.tops:
                raise _Damage(f"the {what} start {offset} is not where a record starts")
        if crc and summary_start:
            self.f.seek(summary_start)
            if zlib.crc32(self.f.read(pos + 9 + 16 - summary_start)) != crc:
                raise _Damage("the summary fails its CRC")
        self.scan.closed = True
        return True


def _qos_name(offered: str) -> QosLike:
    """The project profile of an offered_qos_profiles YAML (data if it cannot tell)."""
    try:
        q = (load_yaml(offered) or [{}])[0]
    except yaml.YAMLError:
        return "data"
    rel, dur = str(q.get("reliability", "")), str(q.get("durability", ""))
    if rel in ("2", "best_effort"):
        return "clock"
    if dur in ("1", "transient_local"):
        return "latched"
    return "data"


def last_stamp(file: Path | str) -> int | None:
    """The newest log time (ns) of an MCAP file's intact messages, by a bounded scan (None:
    no message, or not an MCAP file)."""
    newest: list[int] = []

    def message(_cid: int, stamp: int, _data: bytes) -> None:
        if not newest or stamp > newest[0]:
            newest[:] = [stamp]

    try:
        scan_mcap(file, on_message=message)
    except (BagError, OSError):
        return None
    return newest[0] if newest else None


def _free_bytes(path: Path) -> int:
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return -1


def recover(path: Path | str) -> str:
    """Make a readable bag of a bag folder whose recording was not closed (metadata.yaml
    missing, MCAP without its summary, as a killed recorder leaves it) or whose closed file is
    damaged (truncated, bit flips): every message in an intact record before the first damage
    is written, streamed, to a new closed bag at `path`; the original is kept beside it as
    `<path>.unclosed/` (or `<path>.damaged/`). Needs about the bag's size free on its disk,
    and says so when it is not. Returns a one-line report."""
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: no such bag folder" if not path.exists() else f"{path} is not a bag folder")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: no .mcap file to recover")
    src = files[0]
    closed = (path / "metadata.yaml").exists()
    try:
        first = scan_mcap(src)
    except OSError as err:
        raise BagError(f"{src}: cannot be read: {err.strerror or err}") from None
    if closed and first.intact:
        raise BagError(f"{path} is closed and intact: nothing to recover")
    kept = path.with_name(path.name + (".damaged" if closed else ".unclosed"))
    if kept.exists():
        raise BagError(f"{kept} exists already; move it away first")
    need, free = first.good_bytes + (1 << 20), _free_bytes(path.parent)
    if 0 <= free < need:
        raise BagError(f"recovering {path} needs about {need / 1e6:.1f} MB free on {device_of(path)}, "
                       f"{free / 1e6:.1f} MB are: free space there, or copy {path} to a disk with room and "
                       "recover the copy")
    try:
        path.rename(kept)
    except OSError as err:
        raise BagError(f"cannot recover {path} in place ({err.strerror or err}): copy it somewhere writable "
                       "and recover the copy") from None
    topics: dict[int, str] = {}
    skipped: set[str] = set()
    writer: BagWriter | None = None
    try:
        writer = BagWriter(path, custom_data={"vshp_ros.recovered_from": str(kept / src.name)})

        def channel(cid: int, topic: str, typename: str, qos: str) -> None:
            try:
                writer.add_topic(topic, typename, _qos_name(qos))
                topics[cid] = topic
            except BagError:  # a type this project does not know: not ours to rewrite
                skipped.add(topic)

        def message(cid: int, stamp: int, payload: bytes) -> None:
            if cid in topics:
                writer.write(topics[cid], stamp, payload)

        scan = scan_mcap(kept / src.name, on_message=message, on_channel=channel)
        writer.close()
        if not sum(writer.counts.values()):
            raise _NothingToRecover(f"{path}: no intact message to recover (scan: {scan.why()}); the bag is as it was")
    except BaseException as err:
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.abort()
        shutil.rmtree(path, ignore_errors=True)
        with contextlib.suppress(OSError):
            kept.rename(path)
        if isinstance(err, _NothingToRecover):
            raise BagError(str(err)) from None
        if isinstance(err, OSError) and err.errno == errno.ENOSPC:
            raise BagError(f"no space left on {device_of(path)} while recovering {path}: it needs about "
                           f"{need / 1e6:.1f} MB free; the bag is as it was") from None
        if isinstance(err, OSError):
            raise BagError(f"recovering {path} failed: {err.strerror or err}; the bag is as it was") from None
        raise
    n = sum(writer.counts.values())
    note = f"; not rewritten (unknown types): {', '.join(sorted(skipped))}" if skipped else ""
    return (f"recovered {n} messages on {len(topics)} topics into {path} (scan: {scan.why()}); "
            f"the original is kept in {kept}{note}")
