#!/usr/bin/env python3
"""Read a Cyclone DDS packet capture (`<Tracing><PacketCaptureFile>`, what bench/partition.py
--trace writes per node) and print, per remote writer, what arrived after a given wall time:
the first DATA, HEARTBEAT and GAP and their sequence numbers, and what this process sent back
(ACKNACKs); a tool to see why a reader stayed deaf after a partition (a benchmark aid, no test).

    python bench/rtps_pcap.py RUN/trace/NODE.pcap --after T_WALL [--topics RUN/trace/NODE.log]

Cyclone writes received packets with TTL 128 and sent ones with TTL 255 (ddsi_pcap.c).
"""

from __future__ import annotations

import argparse
import re
import struct
from collections import defaultdict
from pathlib import Path

DATA, DATA_FRAG, HEARTBEAT, GAP, ACKNACK, INFO_DST = 0x15, 0x16, 0x07, 0x08, 0x06, 0x0E


def packets(path: Path):
    """(wall time, received?, src ip:port, dst ip:port, RTPS bytes) of a LINKTYPE_RAW pcap."""
    buf = path.read_bytes()
    off = 24
    while off + 16 <= len(buf):
        sec, usec, incl, _ = struct.unpack_from("<iiII", buf, off)
        off += 16
        pkt = buf[off:off + incl]
        off += incl
        if len(pkt) < 28:
            continue
        ttl = pkt[8]
        src = ".".join(map(str, pkt[12:16])) + ":" + str(struct.unpack_from(">H", pkt, 20)[0])
        dst = ".".join(map(str, pkt[16:20])) + ":" + str(struct.unpack_from(">H", pkt, 22)[0])
        yield sec + usec * 1e-6, ttl == 128, src, dst, pkt[28:]


def _sn(b: bytes, o: int, e: str) -> int:
    hi, lo = struct.unpack_from(e + "iI", b, o)
    return (hi << 32) + lo


def submessages(rtps: bytes):
    """(kind, source guid prefix hex, reader id hex, writer id hex, fields) of one RTPS message."""
    if rtps[:4] != b"RTPS":
        return
    prefix = rtps[8:20].hex()
    o = 20
    while o + 4 <= len(rtps):
        kind, flags = rtps[o], rtps[o + 1]
        e = "<" if flags & 1 else ">"
        (length,) = struct.unpack_from(e + "H", rtps, o + 2)
        body = o + 4
        if kind in (DATA, DATA_FRAG):
            rid, wid = rtps[body + 4:body + 8].hex(), rtps[body + 8:body + 12].hex()
            yield kind, prefix, rid, wid, {"sn": _sn(rtps, body + 12, e)}
        elif kind == HEARTBEAT:
            rid, wid = rtps[body:body + 4].hex(), rtps[body + 4:body + 8].hex()
            yield kind, prefix, rid, wid, {"first": _sn(rtps, body + 8, e), "last": _sn(rtps, body + 16, e),
                                           "final": bool(flags & 2)}
        elif kind == GAP:
            rid, wid = rtps[body:body + 4].hex(), rtps[body + 4:body + 8].hex()
            yield kind, prefix, rid, wid, {"start": _sn(rtps, body + 8, e), "base": _sn(rtps, body + 16, e)}
        elif kind == ACKNACK:
            rid, wid = rtps[body:body + 4].hex(), rtps[body + 4:body + 8].hex()
            (nbits,) = struct.unpack_from(e + "I", rtps, body + 16)
            yield kind, prefix, rid, wid, {"base": _sn(rtps, body + 8, e), "nbits": nbits}
        elif kind == INFO_DST:
            yield kind, prefix, "", "", {"dst": rtps[body:body + 12].hex()}
        if length == 0:
            break
        o = body + length


def topics_of(*logs: Path) -> dict[str, str]:
    """guid (prefix hex + entity id hex) -> topic name, from Cyclone discovery traces: a
    process's own endpoints ("WRITER a:b:c:e QOS={...topic_name="rt/x"...") and the SEDP of
    remote ones ("SEDP ST0 a:b:c:e ... topic_name=...")."""
    out = {}
    pat = re.compile(r"\b([0-9a-f]+):([0-9a-f]+):([0-9a-f]+):([0-9a-f]+)\b.*?topic_name=\"([^\"]+)\"")
    for log in logs:
        for line in log.read_text(errors="replace").splitlines():
            mt = pat.search(line)
            if mt:
                a, b, c, e = (int(x, 16) for x in mt.groups()[:4])
                out[f"{a:08x}{b:08x}{c:08x}{e:08x}"] = mt.group(5)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pcap", type=Path)
    ap.add_argument("--after", type=float, required=True, help="wall time (s since the epoch)")
    ap.add_argument("--window", type=float, default=6.0)
    ap.add_argument("--topics", type=Path, nargs="*", default=[], help="the run's Cyclone traces (NODE.log)")
    args = ap.parse_args()
    names = topics_of(*args.topics)
    first: dict[tuple, dict] = defaultdict(dict)
    last_before: dict[tuple, float] = {}
    for t, rx, src, dst, rtps in packets(args.pcap):
        for kind, prefix, rid, wid, f in submessages(rtps):
            if kind == INFO_DST:
                continue
            key = ("rx" if rx else "tx", src if rx else dst, prefix + wid if rx else "", rid if not rx else wid)
            if t < args.after:
                last_before[key] = t
                continue
            if t > args.after + args.window:
                continue
            d = first[key]
            label = {DATA: "DATA", DATA_FRAG: "DATA", HEARTBEAT: "HB", GAP: "GAP", ACKNACK: "ACKNACK"}[kind]
            if label not in d:
                d[label] = (t - args.after, f)
            d[label + "_n"] = d.get(label + "_n", 0) + 1
    for key in sorted(first, key=lambda k: min(v[0] for v in first[k].values() if isinstance(v, tuple))):
        d = first[key]
        parts = [f"{k} +{v[0]:.3f}s {v[1]} (n={d[k + '_n']})" for k, v in d.items() if isinstance(v, tuple)]
        before = last_before.get(key)
        print(f"{key[0]} {key[1]} {names.get(key[2], key[3])}: "
              f"last before {'-' if before is None else f'{before - args.after:+.3f}s'}; " + "; ".join(parts))


if __name__ == "__main__":
    main()
