"""QoS profiles, set explicitly on every reader and writer (DESIGN.md §5): cyclonedds-python's
reader default (best effort, depth 1) would drop samples, and a ROS 2 peer matches on these.

- data:    RELIABLE, VOLATILE, KEEP_LAST 10 (ROS 2's default profile)
- clock:   BEST_EFFORT, VOLATILE, KEEP_LAST 1 (/clock, as ROS 2 publishes it)
- latched: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 10 (the events topic: late joiners get them)
- discovery: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1 (ros_discovery_info)

Readers may ask for a deeper history than the writer keeps (the sync clock and the recorder
must not lose a sample while the process is busy); depth is a local matter and does not
affect matching with ROS 2 peers.
"""

from __future__ import annotations

from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration

from ...bag import QOS_PROFILES

#: name: (reliable, transient_local, depth), from the one table of profiles in bag.py
PROFILES = {name: (q.reliable, q.transient_local, q.depth) for name, q in QOS_PROFILES.items()}

_XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)


def profile(name: str) -> tuple[bool, bool, int]:
    if name not in PROFILES:
        raise ValueError(f"unknown QoS profile '{name}'; known: {', '.join(PROFILES)}")
    return PROFILES[name]


def writer_qos(name: str, user_data: bytes | None = None, keep_all: bool = False,
               blocking_s: float | None = None, reliable: bool | None = None) -> Qos:
    """A writer of profile `name`. `keep_all` (reliable profiles only) keeps every sample
    until all reliable readers acknowledged it and blocks `write` up to `blocking_s` when
    they fall behind: the sync clock uses it so a stalled reader (the recorder) is waited
    for instead of losing samples. History is not matched against readers, so a ROS 2 peer
    sees the same profile. `reliable` overrides the profile's reliability: the sync clock
    sends /clock reliably too (a reliable writer still matches ROS 2's best-effort /clock
    readers), so the recorder can be lossless there."""
    rel, latched, depth = profile(name)
    reliable = rel if reliable is None else reliable
    keep_all = keep_all and reliable and not latched
    blocking = duration(seconds=blocking_s if blocking_s is not None else 1)
    policies = [
        Policy.Reliability.Reliable(max_blocking_time=blocking) if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        Policy.History.KeepAll if keep_all else Policy.History.KeepLast(depth=depth),
        _XCDR1,
    ]
    if user_data is not None:
        policies.append(Policy.Userdata(data=user_data))
    return Qos(*policies)


def reader_qos(name: str, user_data: bytes | None = None, depth: int | None = None,
               keep_all: bool = False, reliable: bool | None = None) -> Qos:
    """A reader of profile `name`; `depth` deepens its history, `keep_all` makes it KEEP_ALL
    (lossless against a reliable writer: the writer waits rather than overwrite);
    `reliable` overrides the profile's reliability (it matches only reliable writers)."""
    rel, latched, default_depth = profile(name)
    reliable = rel if reliable is None else reliable
    history = Policy.History.KeepAll if keep_all else Policy.History.KeepLast(depth=depth or default_depth)
    policies = [
        Policy.Reliability.Reliable(max_blocking_time=duration(seconds=1)) if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        history,
        _XCDR1,
    ]
    if user_data is not None:
        policies.append(Policy.Userdata(data=user_data))
    return Qos(*policies)
