"""rosbag2 bags: version 9 MCAP with QoS, message definitions and type hashes, self-describing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from msg_samples import sample
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import storage_mcap as mcap
from rosbags.typesys import get_types_from_msg

from vshp_ros import bag
from vshp_ros import messages as m
from vshp_ros.models.layout import N_HYDRAULIC
from vshp_ros.nodes import base as topics

REPO = Path(__file__).resolve().parents[1]

# Every message type on the topic of docs/architecture.md §3 (or a test topic), with its QoS.
TOPICS = [
    (topics.CLOCK, m.CLOCK, "clock"),
    (topics.MEASUREMENT, m.PLANT_MEASUREMENT, "data"),
    (topics.VOLTAGE, m.VOLTAGE_PHASOR, "data"),
    (topics.STATE, m.PLANT_STATE, "data"),
    (topics.EVENTS, m.GRID_EVENT, "latched"),
    (topics.FREQUENCY, m.FREQUENCY_ESTIMATE, "data"),
    (topics.POWER_BALANCE, m.POWER_BALANCE, "data"),
    (topics.KALMAN, m.HYDRAULIC_ESTIMATE, "data"),
    (topics.SETPOINTS, m.SETPOINTS, "data"),
    (topics.MPC_DIAGNOSTICS, m.MPC_DIAGNOSTICS, "data"),
    (topics.VSG_COMMAND, m.CONVERTER_COMMAND, "data"),
]
N_TICKS = 7


def write_sample_bag(path: Path) -> dict[str, list[bytes]]:
    written: dict[str, list[bytes]] = {topic: [] for topic, _, _ in TOPICS}
    with bag.BagWriter(path, TOPICS) as writer:
        for k in range(N_TICKS):
            for topic, typename, _ in TOPICS:
                if topic == topics.EVENTS and k not in (0, 4):
                    continue  # sporadic, as the plant publishes events
                msg = sample(typename, k)
                writer.write_message(topic, msg)
                written[topic].append(m.serialize(msg))
    return written


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[bytes]]]:
    path = tmp_path_factory.mktemp("bags") / "bag"
    return path, write_sample_bag(path)


def test_every_message_type_reads_back_unchanged(sample_bag):
    path, written = sample_bag
    read: dict[str, list[bytes]] = {topic: [] for topic in written}
    with Reader(path) as reader:
        store = bag.typestore_from_bag(reader.connections)
    for topic, msg in bag.read_messages(path):
        read[topic].append(bytes(store.serialize_cdr(msg, msg.__msgtype__)))
    assert read == written
    # and field by field, for a message with arrays, strings and integers
    diag = [msg for topic, msg in bag.read_messages(path, [topics.MPC_DIAGNOSTICS])]
    assert len(diag) == N_TICKS
    assert diag[3].status == "status-3" and diag[3].iterations == 3 + 5
    np.testing.assert_array_equal(diag[3].predicted_omega, np.arange(6) * 0.5 + 3)
    assert m.stamp_ns(diag[3]) == 30_000_000


def test_messages_come_in_timestamp_order(tmp_path):
    path = tmp_path / "bag"
    with bag.BagWriter(path, [(topics.MEASUREMENT, m.PLANT_MEASUREMENT, "data"),
                              (topics.SETPOINTS, m.SETPOINTS, "data")]) as writer:
        for k in (5, 1, 3):
            writer.write_message(topics.MEASUREMENT, m.make(m.PLANT_MEASUREMENT, k * 0.01, g=k))
        writer.write_message(topics.SETPOINTS, m.make(m.SETPOINTS, 0.02, g_ref=2.0))
    stamps = [m.stamp_ns(msg) for _, msg in bag.read_messages(path)]
    assert stamps == sorted(stamps) == [10_000_000, 20_000_000, 30_000_000, 50_000_000]


def _chunk_message_index_counts(mcap_file: Path) -> list[int]:
    """For each chunk index record (op 0x08) of an MCAP file: how many channels' message
    indexes it points to. rosbag2's MCAP reader (ros2 bag play, info) refuses a bag with a
    chunk whose count is 0: "cannot read MCAP in time order with no message indexes"."""
    import struct

    data = mcap_file.read_bytes()
    pos, counts = 8, []  # after the magic
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x08:  # chunk index: start, end, chunk start, chunk length, then the offsets map
            counts.append(struct.unpack_from("<I", data, pos + 9 + 32)[0] // 10)
        pos += 9 + length
    return counts


def test_a_flush_before_any_message_leaves_a_bag_rosbag2_can_play(tmp_path):
    """The recorder flushes on a timer from the start, before messages arrive (a killed
    recorder then loses at most one flush period): every chunk must index its messages."""
    path = tmp_path / "bag"
    with bag.BagWriter(path, [(topics.MEASUREMENT, m.PLANT_MEASUREMENT, "data")]) as writer:
        writer.flush()  # topics declared, nothing written yet
        for k in range(3):
            writer.write_message(topics.MEASUREMENT, m.make(m.PLANT_MEASUREMENT, k * 0.01, g=k))
            writer.flush()
        writer.flush()
    counts = _chunk_message_index_counts(next(path.glob("*.mcap")))
    assert counts and all(c > 0 for c in counts), counts
    assert len(list(bag.read_messages(path))) == 3


def test_metadata_is_version_9_mcap_with_qos_and_type_hashes(sample_bag):
    path, written = sample_bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["bag.mcap"]
    assert info["message_count"] == sum(len(v) for v in written.values())
    by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(by_topic) == {topic for topic, _, _ in TOPICS}
    for topic, typename, qos in TOPICS:
        meta = by_topic[topic]["topic_metadata"]
        assert meta["type"] == typename
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == m.typestore().hash_rihs01(typename)
        assert by_topic[topic]["message_count"] == len(written[topic])
        (profile,) = meta["offered_qos_profiles"]
        expected = bag.QOS_PROFILES[qos]
        assert profile["reliability"] == ("reliable" if expected.reliable else "best_effort")
        assert profile["durability"] == ("transient_local" if expected.transient_local else "volatile")
        assert profile["history"] == "keep_last" and profile["depth"] == expected.depth
        assert profile["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        assert profile["liveliness"] == "automatic"
    assert by_topic[topics.CLOCK]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert by_topic[topics.EVENTS]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert by_topic[topics.EVENTS]["message_count"] == 2
    # custom_data is a mapping (rosbag2 iterates it)
    assert info["custom_data"] == {"vshp_ros.writer": "vshp_ros.bag"}


def _mcap_channels(path: Path) -> dict[str, dict[str, str]]:
    """topic -> channel metadata of the top-level Channel records (the summary section) of an
    MCAP file, parsed by the MCAP specification rather than by rosbags."""
    raw = path.read_bytes()
    assert raw.startswith(b"\x89MCAP0\r\n")
    pos, out = 8, {}

    def string(buf: bytes, at: int) -> tuple[str, int]:
        n = int.from_bytes(buf[at:at + 4], "little")
        return buf[at + 4:at + 4 + n].decode(), at + 4 + n

    while pos < len(raw) - 8:
        op, length = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], "little")
        body = raw[pos + 9:pos + 9 + length]
        pos += 9 + length
        if op != 0x04:
            continue
        topic, at = string(body, 4)
        _, at = string(body, at)  # message encoding
        end = at + 4 + int.from_bytes(body[at:at + 4], "little")
        at += 4
        meta = {}
        while at < end:
            key, at = string(body, at)
            meta[key], at = string(body, at)
        out[topic] = meta
    return out


def test_mcap_channels_carry_qos_and_type_hash_like_rosbag2(sample_bag):
    path, _ = sample_bag
    channels = _mcap_channels(path / "bag.mcap")
    assert set(channels) == {topic for topic, _, _ in TOPICS}
    for topic, typename, qos in TOPICS:
        assert channels[topic]["topic_type_hash"] == m.typestore().hash_rihs01(typename)
        (profile,) = yaml.safe_load(channels[topic]["offered_qos_profiles"])
        assert profile["depth"] == bag.QOS_PROFILES[qos].depth
    assert yaml.safe_load(channels[topics.CLOCK]["offered_qos_profiles"])[0]["reliability"] == "best_effort"
    reader = mcap.McapReader(path / "bag.mcap")
    reader.open()
    try:
        conns = {c.topic: c for c in reader.connections}
    finally:
        reader.close()
    assert conns[topics.SETPOINTS].msgdef.format.name == "MSG"  # schema encoding ros2msg


def test_embedded_definitions_alone_decode_the_bag(sample_bag):
    path, _ = sample_bag
    with Reader(path) as reader:
        conns = {c.topic: c for c in reader.connections}
        store = bag.typestore_from_bag(reader.connections)
        # the store knows only what the bag embeds: our types and their dependencies (rosbags'
        # empty store always holds builtin_interfaces Time and Duration)
        assert set(store.types) - {"builtin_interfaces/msg/Duration"} == {
            *(typename for _, typename, _ in TOPICS),
            "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
        }
        for topic, typename, _ in TOPICS:
            assert store.hash_rihs01(typename) == conns[topic].digest == m.typestore().hash_rihs01(typename)
        for conn, _, data in reader.messages():
            msg = store.deserialize_cdr(data, conn.msgtype)
            assert bytes(store.serialize_cdr(msg, conn.msgtype)) == data
    setpoints = conns[topics.SETPOINTS].msgdef.data
    # rosbag2's layout: the type's .msg text (with its comments), then `MSG: pkg/Type` sections
    assert setpoints.startswith("# Setpoints from the turbine/plant controller.\nstd_msgs/Header header\n")
    assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in setpoints
    assert "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec" in setpoints
    clock = conns[topics.CLOCK].msgdef.data
    assert clock.startswith("builtin_interfaces/Time clock\n")


def test_definitions_are_independent_of_our_typestore(tmp_path, monkeypatch):
    """A bag written with one definition decodes after msg_defs changed (or is absent)."""
    path = tmp_path / "bag"
    with bag.BagWriter(path, [(topics.SETPOINTS, m.SETPOINTS, "data")]) as writer:
        writer.write_message(topics.SETPOINTS, m.make(m.SETPOINTS, 1.5, p_g_ref=0.7, g_ref=0.9, source="mpc"))
    monkeypatch.setattr(m, "typestore", lambda: pytest.fail("read_messages must not use our typestore"))
    ((topic, msg),) = list(bag.read_messages(path))
    assert topic == topics.SETPOINTS
    assert (msg.p_g_ref, msg.g_ref, msg.source) == (0.7, 0.9, "mpc")
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_000


def test_message_definition_of_our_type_has_the_hash_of_its_definition():
    text, rihs01 = bag.message_definition(m.HYDRAULIC_ESTIMATE)
    types = get_types_from_msg(text, m.HYDRAULIC_ESTIMATE)
    assert set(types) == {m.HYDRAULIC_ESTIMATE, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"}
    assert rihs01 == m.typestore().hash_rihs01(m.HYDRAULIC_ESTIMATE)
    assert rihs01.startswith("RIHS01_") and len(rihs01) == 7 + 64
    assert f"float64[{N_HYDRAULIC**2}] covariance" in text  # n x n of the layout (models/layout.py)


def test_stamp_from_cdr_reads_the_leading_time():
    msg = m.make(m.PLANT_STATE, 12.345, delta_f=0.1)
    assert bag.stamp_from_cdr(m.serialize(msg)) == m.stamp_ns(msg) == 12_345_000_000
    assert bag.stamp_from_cdr(m.serialize(m.clock(3.01))) == 3_010_000_000
    with pytest.raises(bag.BagError):
        bag.stamp_from_cdr(b"\x01\x02")


def test_info_summarises_counts_types_and_storage(sample_bag):
    path, written = sample_bag
    text = bag.info(path)
    assert "Storage id:        mcap" in text
    assert "Version:           9" in text
    assert f"Messages:          {sum(len(v) for v in written.values())}" in text
    assert "Duration:          0.060000000s" in text
    for topic, typename, _ in TOPICS:
        (line,) = [ln for ln in text.splitlines() if f"Topic: {topic} " in ln]
        assert f"Type: {typename}" in line
        assert f"Count: {len(written[topic]):6d}" in line
    assert "QoS: best_effort, volatile, keep_last 1" in text


def test_cli_bag_info_prints_the_summary(sample_bag):
    path, written = sample_bag
    out = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "bag-info", str(path)], cwd=REPO,
                         capture_output=True, text=True, check=True).stdout
    assert "Storage id:        mcap" in out
    (line,) = [ln for ln in out.splitlines() if f"Topic: {topics.EVENTS} " in ln]
    assert "Count:      2" in line and m.GRID_EVENT in line
    assert f"Messages:          {sum(len(v) for v in written.values())}" in out


def test_cli_bag_info_on_a_folder_that_is_no_bag(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "bag-info", str(tmp_path)], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "is not a rosbag2 bag: no metadata.yaml" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("make_path, expected", [
    (lambda p: p / "missing", "no such bag folder"),
    (lambda p: p, "no metadata.yaml"),
    (lambda p: (p / "x.txt").write_text("hi") and p / "x.txt", "a bag is a folder"),
])
def test_read_and_info_refuse_a_path_that_is_no_bag(tmp_path, make_path, expected):
    path = make_path(tmp_path)
    with pytest.raises(bag.BagError, match=expected):
        list(bag.read_messages(path))
    with pytest.raises(bag.BagError, match=expected):
        bag.info(path)


def test_unclosed_recording_is_named(tmp_path):
    (tmp_path / "bag.mcap").write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(bag.BagError, match="recording was not closed"):
        bag.info(tmp_path)


def test_corrupt_metadata_is_a_bag_error(tmp_path):
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(bag.BagError, match="not a readable rosbag2 bag"):
        list(bag.read_messages(tmp_path))


def test_writer_refuses_misuse(tmp_path):
    path = tmp_path / "bag"
    writer = bag.BagWriter(path, [(topics.SETPOINTS, m.SETPOINTS, "data")])
    with pytest.raises(bag.BagError, match="not a topic of this bag"):
        writer.write(topics.MEASUREMENT, 0, b"")
    with pytest.raises(bag.BagError, match="unknown QoS profile"):
        writer.add_topic(topics.MEASUREMENT, m.PLANT_MEASUREMENT, "fast")
    with pytest.raises(bag.BagError, match="already in the bag with type"):
        writer.add_topic(topics.SETPOINTS, m.PLANT_MEASUREMENT)
    with pytest.raises(bag.BagError, match="unknown message type"):
        writer.add_topic("/x", "vshp_msgs/msg/Nope")
    writer.add_topic(topics.MEASUREMENT, m.PLANT_MEASUREMENT)  # late topics are fine
    writer.write_message(topics.MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.0))
    writer.close()
    writer.close()
    with pytest.raises(bag.BagError, match="closed"):
        writer.write_message(topics.SETPOINTS, m.make(m.SETPOINTS, 0.0))
    assert bag.message_counts(path) == {topics.SETPOINTS: 0, topics.MEASUREMENT: 1}
    with pytest.raises(bag.BagError, match="exists already"):
        bag.BagWriter(path)


def test_writer_closes_the_bag_when_its_block_fails(tmp_path):
    path = tmp_path / "bag"
    with pytest.raises(RuntimeError), bag.BagWriter(path, [(topics.SETPOINTS, m.SETPOINTS, "data")]) as writer:
        writer.write_message(topics.SETPOINTS, m.make(m.SETPOINTS, 0.0))
        raise RuntimeError("recorder interrupted")
    assert bag.message_counts(path) == {topics.SETPOINTS: 1}
