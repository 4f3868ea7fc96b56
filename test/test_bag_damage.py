"""Bounded bag tools (issue 17 item 5): `vshp bag-info` and `--recover` end on any input.

Every fixture is made here: a bag written with BagWriter, then bit-flipped, truncated, left
unclosed or replaced by garbage. The library calls must end with a BagError (or succeed);
the CLI must exit 0 or 2 with one line on stderr, within 10 s."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from msg_samples import sample

from vshp_ros import bag
from vshp_ros import messages as m
from vshp_ros.nodes import base as topics

REPO = Path(__file__).resolve().parents[1]
TOPICS = [(topics.STATE, m.PLANT_STATE, "data"), (topics.SETPOINTS, m.SETPOINTS, "data"),
          (topics.EVENTS, m.GRID_EVENT, "latched")]
N_TICKS = 400  # a few chunks of ~1 MiB would be slow to write; flush makes several small ones


def write_bag(path: Path, closed: bool = True) -> int:
    """A bag of several chunks (a flush every 50 ticks), closed or left as a killed recorder
    leaves it; returns its message count."""
    writer = bag.BagWriter(path, TOPICS)
    n = 0
    for k in range(N_TICKS):
        for topic, typename, _ in TOPICS:
            if topic == topics.EVENTS and k % 100:
                continue
            msg = sample(typename, k)
            writer.write(topic, int(k * 1e7), m.serialize(msg))
            n += 1
        if k % 50 == 49:
            writer.flush()
    if closed:
        writer.close()
    else:
        writer.flush()
        writer.abort()
    return n


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    path = tmp_path_factory.mktemp("good") / "bag"
    return path, write_bag(path)


def damaged_copy(src: Path, dst: Path, mutate) -> Path:
    shutil.copytree(src, dst)
    f = dst / "bag.mcap"
    f.write_bytes(bytes(mutate(bytearray(f.read_bytes()))))
    return dst


def cli(*args: str, timeout: float = 10.0) -> tuple[int, str, str, float]:
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})
    return proc.returncode, proc.stdout, proc.stderr, time.monotonic() - start


def test_a_good_bag_scans_whole_and_closed(good):
    path, n = good
    scan = bag.scan_mcap(path / "bag.mcap", on_message=lambda *a: None)
    assert scan.intact and scan.messages == n and scan.why() == "complete"
    assert len(scan.channels) == len(TOPICS)


def test_the_bit_flipped_unclosed_mcap_of_issue_17_ends(tmp_path):
    """The case that spun at 100 % CPU: a channel's metadata length flipped to a huge value."""
    path = tmp_path / "bag"
    write_bag(path, closed=False)
    data = bytearray((path / "bag.mcap").read_bytes())
    i = data.index(b"offered_qos_profiles") - 8  # the metadata map's u32 length is before its first key
    data[i + 3] ^= 0x40
    (path / "bag.mcap").write_bytes(bytes(data))
    rc, out, err, wall = cli("bag-info", "--recover", str(path))
    assert wall < 10
    assert rc == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "no intact message to recover" in err and "channel at +" in err and "has a field of" in err
    assert not (tmp_path / "bag.unclosed").exists() and (path / "bag.mcap").read_bytes() == bytes(data)


def test_an_unclosed_bag_is_recovered_whole(tmp_path):
    path = tmp_path / "bag"
    n = write_bag(path, closed=False)
    with pytest.raises(bag.BagError, match="not closed"):
        bag.info(path)
    report = bag.recover(path)
    assert f"recovered {n} messages on 3 topics" in report
    assert sum(bag.message_counts(path).values()) == n
    assert (tmp_path / "bag.unclosed" / "bag.mcap").exists()


def test_a_closed_but_truncated_bag_is_recovered_up_to_the_damage(good, tmp_path):
    src, n = good
    size = (src / "bag.mcap").stat().st_size
    path = damaged_copy(src, tmp_path / "bag", lambda d: d[:size // 2])
    rc, out, err, wall = cli("bag-info", str(path))
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "damaged" in err and "--recover" in err, err
    rc, out, err, wall = cli("bag-info", "--recover", str(path))
    assert rc == 0 and out.startswith("recovered ") and "damaged" in out.splitlines()[0], err
    assert wall < 10
    kept = sum(bag.message_counts(path).values())
    assert 0.3 * n < kept < n, (kept, n)  # the chunks before the cut, all of them
    stamps = [m.stamp_ns(msg) for _, msg in bag.read_messages(path, [topics.STATE])]
    assert stamps == [int(k * 1e7) for k in range(len(stamps))]  # from the start, none skipped
    assert (tmp_path / "bag.damaged" / "bag.mcap").exists()


def test_an_intact_bag_has_nothing_to_recover(good, tmp_path):
    path = damaged_copy(good[0], tmp_path / "bag", lambda d: d)
    with pytest.raises(bag.BagError, match="closed and intact: nothing to recover"):
        bag.recover(path)


def test_garbage_that_is_no_mcap(tmp_path):
    path = tmp_path / "bag"
    path.mkdir()
    (path / "bag.mcap").write_bytes(random.Random(0).randbytes(10_000))
    rc, out, err, wall = cli("bag-info", "--recover", str(path))
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not an MCAP file" in err, err
    (path / "bag.mcap").write_bytes(bag.MAGIC + random.Random(1).randbytes(10_000))  # magic, then noise
    rc, out, err, wall = cli("bag-info", "--recover", str(path))
    assert rc == 2 and not out and wall < 10
    assert len(err.strip().splitlines()) == 1 and "no intact message to recover" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]  # left as it was


def test_metadata_that_is_garbage_is_one_line(good, tmp_path):
    path = damaged_copy(good[0], tmp_path / "bag", lambda d: d)
    (path / "metadata.yaml").write_bytes(b"rosbag2_bagfile_information: [\x00\xff" + b"{" * 5000)
    rc, out, err, wall = cli("bag-info", str(path))
    assert rc == 2 and not out and wall < 10
    assert len(err.strip().splitlines()) == 1 and "metadata.yaml" in err, err


def test_metadata_that_is_an_alias_bomb_is_refused_at_once(good, tmp_path):
    """A 1 KB metadata.yaml whose aliases would expand to billions of nodes (issue 17's bomb)."""
    path = damaged_copy(good[0], tmp_path / "bag", lambda d: d)
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    (path / "metadata.yaml").write_text("\n".join(lines) + "\nrosbag2_bagfile_information: *a9\n")
    rc, out, err, wall = cli("bag-info", str(path))
    assert rc == 2 and not out and wall < 10
    assert len(err.strip().splitlines()) == 1 and "metadata.yaml" in err and "alias" in err, err


@pytest.mark.parametrize("closed", [True, False], ids=["closed", "unclosed"])
def test_random_damage_always_ends_with_a_result_or_a_bag_error(tmp_path, closed):
    """90 damaged copies each (bit flips, truncations, spliced noise): info, recover and
    read_messages each return or raise BagError, never anything else, and never hang."""
    src = tmp_path / "bag"
    write_bag(src, closed=closed)
    data = (src / "bag.mcap").read_bytes()
    rng = random.Random(17 + closed)
    outcomes = {"read": 0, "refused": 0}
    for i in range(90):
        d = bytearray(data)
        if i % 3 == 0:
            for _ in range(rng.randint(1, 8)):
                j = rng.randrange(len(d))
                d[j] ^= 1 << rng.randrange(8)
        elif i % 3 == 1:
            d = d[:rng.randrange(len(d))]
        else:
            j = rng.randrange(len(d))
            d[j:j + 64] = rng.randbytes(64)
        path = tmp_path / f"{i}" / "bag"
        shutil.copytree(src, path)
        (path / "bag.mcap").write_bytes(bytes(d))
        start = time.monotonic()
        for step in (bag.info, bag.recover, lambda p: list(bag.read_messages(p))):
            try:
                step(path)
                outcomes["read"] += 1
            except bag.BagError as err:
                assert "\n" not in str(err)
                outcomes["refused"] += 1
        assert time.monotonic() - start < 10, i
        shutil.rmtree(path.parent)
    assert outcomes["read"] and outcomes["refused"], outcomes  # both outcomes happen: the test can fail


def test_a_bag_with_compressed_chunks_reads_and_a_damaged_one_is_refused(tmp_path):
    """`ros2 bag record` can compress MCAP chunks (zstd, lz4): the scan decompresses them,
    bounded by the size the chunk declares."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    path = tmp_path / "bag"
    writer = Writer(path, version=9, storage_plugin=bag.StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    msgdef, digest = bag.message_definition(m.PLANT_STATE)
    conn = writer.add_connection(topics.STATE, m.PLANT_STATE, msgdef=msgdef, rihs01=digest)
    for k in range(50):
        writer.write(conn, int(k * 1e7), m.serialize(sample(m.PLANT_STATE, k)))
    writer.close()
    assert bag.scan_mcap(path / "bag.mcap", on_message=lambda *a: None).messages == 50
    assert len(list(bag.read_messages(path))) == 50
    data = bytearray((path / "bag.mcap").read_bytes())
    i = data.index(b"zstd") + 4 + 8 + 20  # into the compressed records of the (first) chunk
    data[i] ^= 0xFF
    (path / "bag.mcap").write_bytes(bytes(data))
    with pytest.raises(bag.BagError, match="damaged"):
        bag.info(path)
