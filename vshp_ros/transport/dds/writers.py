"""Second writers on a topic with one producer (issue 14 item 7), for the recorder.

Without DDS security any participant can announce the run id (README "Faults and isolation"),
so a writer's USER_DATA cannot tell the run's MPC from a spoofer that copies it. What can be
told is that a topic the schedule gives one producer has two writers claiming the run at
once. Per such topic the *own* writer is the first one heard (the run's node: the recorder is
matched with every producer before the run starts); a writer heard while the own one is alive
(it wrote within `window_s`) is a *second writer*: counted, warned about, its messages kept in
the bag under TOPIC/second_writer_N, never mixed into the topic itself, so the bag's topic
and timeseries.csv hold the run's own writer only. The recorder `seed`s each topic's own
writer with the one run writer matched when the run starts, so a spoofer that writes before
the run's node has written its first message is still the second writer. A new writer after
the own one has been silent for `window_s` succeeds it (a restarted node, transport/restart.py):
the restart delay (dds_transport.restart.delay_s) plus a node's start-up is longer than the
window; an own writer that has not written yet is succeeded only once it is gone (`alive`). A spoofer that
waits until the real node is gone cannot be told from a restart; protection (models/
protection.py) is the last line against that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: a writer of a one-producer topic that wrote within this many (wall) seconds is alive
SECOND_WRITER_WINDOW_S = 1.0
#: second writers remembered per topic
WRITERS_KEPT = 20


@dataclass
class _Topic:
    own: str | None = None
    own_last: float | None = None  # None: seeded, not heard yet
    own_messages: int = 0
    successions: list[dict[str, Any]] = field(default_factory=list)
    second: dict[str, dict[str, Any]] = field(default_factory=dict)  # guid -> {index, messages, first_s}


class WriterWatch:
    """Classifies each trusted sample of a one-producer topic by its writer (`classify`)."""

    def __init__(self, window_s: float = SECOND_WRITER_WINDOW_S):
        self.window_s = window_s
        self.topics: dict[str, _Topic] = {}

    def seed(self, topic: str, writer: str) -> None:
        """`writer` is the topic's own writer (matched at the run's start) before it writes."""
        self.topics.setdefault(topic, _Topic()).own = writer

    def classify(self, topic: str, writer: str, now_s: float, alive: Callable[[str], bool] | None = None) -> int:
        """0: the topic's own writer; N > 0: its N-th second writer. `alive(guid)`: is that
        writer still matched (asked only of a seeded own writer not heard yet)."""
        t = self.topics.setdefault(topic, _Topic())
        if t.own is None or (writer != t.own and writer not in t.second and self._gone(t, now_s, alive)):
            if t.own is not None:
                silent = None if t.own_last is None else round(now_s - t.own_last, 3)
                t.successions.append({"from": t.own, "to": writer, "silent_s": silent})
            t.own, t.own_last = writer, now_s
        if writer == t.own:
            t.own_last = now_s
            t.own_messages += 1
            return 0
        entry = t.second.get(writer)
        if entry is None:
            if len(t.second) >= WRITERS_KEPT:  # beyond: counted with the last one kept
                entry = list(t.second.values())[-1]
            else:
                entry = t.second[writer] = {"index": len(t.second) + 1, "messages": 0, "first_s": now_s}
        entry["messages"] += 1
        return entry["index"]

    def _gone(self, t: _Topic, now_s: float, alive: Callable[[str], bool] | None) -> bool:
        if t.own_last is None:
            return alive is not None and not alive(t.own)
        return now_s - t.own_last > self.window_s

    def first_message(self, topic: str, writer: str) -> bool:
        e = self.topics.get(topic, _Topic()).second.get(writer)
        return e is not None and e["messages"] == 1

    def report(self) -> dict[str, Any]:
        """The recorder report's "writers": per topic with a second writer or a succession."""
        out = {}
        for topic, t in self.topics.items():
            if t.second or t.successions:
                out[topic] = {"own": t.own, "own_messages": t.own_messages, "successions": t.successions,
                              "second_writers": {g: {"topic": second_topic(topic, e["index"]), **e}
                                                 for g, e in t.second.items()}}
        return out


def second_topic(wire_topic: str, index: int) -> str:
    """Where the bag keeps a second writer's messages."""
    return f"{wire_topic}/second_writer_{index}"
