"""A user-space impaired link between two network namespaces (netns_support.py; not a test
module): this kernel has no netem qdisc, so delay, jitter, loss and duplication are applied
here, to raw IP packets moved between a TUN device in each namespace.

    ip netns exec NS_A python tun_relay.py DEV_A NS_B DEV_B [--delay-ms D] [--jitter-ms J]
                                           [--loss P] [--duplicate P] [--seed S]

Creates DEV_A in this process's namespace and DEV_B in NS_B (setns), prints "ready", then
forwards until SIGTERM or SIGINT, when it prints one JSON line of counts on stderr. Each
packet is dropped with probability P_loss, otherwise delivered after D + U(-J, J) ms (so
jitter reorders), and delivered once more, independently delayed, with probability P_dup.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import signal
import struct
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000
CLONE_NEWNET = 0x40000000


def open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH22x", name.encode(), IFF_TUN | IFF_NO_PI))
    os.set_blocking(fd, False)
    return fd


def enter_netns(name: str) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {name}")
    finally:
        os.close(fd)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("dev_a")
    ap.add_argument("ns_b")
    ap.add_argument("dev_b")
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--jitter-ms", type=float, default=0.0)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--duplicate", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    a = open_tun(args.dev_a)
    enter_netns(args.ns_b)
    b = open_tun(args.dev_b)
    peer = {a: b, b: a}
    counts = {"received": 0, "dropped": 0, "duplicated": 0, "delivered": 0}
    queue: list[tuple[float, int, int, bytes]] = []  # (due, seq, out fd, packet)
    seq = 0
    stop = False

    def on_signal(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def delay_s() -> float:
        return max(0.0, args.delay_ms + rng.uniform(-args.jitter_ms, args.jitter_ms)) * 1e-3

    print("ready", flush=True)
    while not stop:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, out, packet = heapq.heappop(queue)
            try:
                os.write(out, packet)
                counts["delivered"] += 1
            except OSError:  # the device is down (a partition): the packet is lost
                counts["dropped"] += 1
        timeout = max(0.0, queue[0][0] - now) if queue else 0.2
        try:
            ready, _, _ = select.select([a, b], [], [], timeout)
        except InterruptedError:
            continue
        for fd in ready:
            while True:
                try:
                    packet = os.read(fd, 65535)
                except (BlockingIOError, OSError):
                    break
                counts["received"] += 1
                if rng.random() < args.loss:
                    counts["dropped"] += 1
                    continue
                copies = 2 if rng.random() < args.duplicate else 1
                counts["duplicated"] += copies - 1
                for _ in range(copies):
                    seq += 1
                    heapq.heappush(queue, (time.monotonic() + delay_s(), seq, peer[fd], packet))
    print(json.dumps(counts), file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
