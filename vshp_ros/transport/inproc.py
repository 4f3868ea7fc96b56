"""In-process lockstep runtime (docs/architecture.md §4): all nodes in one process, one loop,
deterministic. At tick k the nodes due step in dataflow order, each with the newest inputs;
a node later in the order therefore sees this tick's outputs of those before it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ..nodes.base import Node

#: where every message of the run goes as well: sink(topic, msg) (a results.ResultStream)
Sink = Callable[[str, Any], None]


class LockstepRuntime:
    def __init__(self, nodes: Sequence[Node], tick_s: float, recorder: Sink | None = None):
        self.nodes = list(nodes)
        for node in self.nodes:
            node.set_clock("lockstep")
        self.tick_s = tick_s
        self.recorder = recorder
        self._subscribers: dict[str, list[Node]] = {}
        for node in self.nodes:
            for port in node.inputs:
                self._subscribers.setdefault(port.topic, []).append(node)

    def publish(self, topic: str, msg: Any) -> None:
        for node in self._subscribers.get(topic, ()):
            node.receive(topic, msg)
        if self.recorder is not None:
            self.recorder(topic, msg)

    def run(self, n_ticks: int, progress: Callable[[int, int], None] | None = None) -> None:
        """Run ticks 0..n_ticks (inclusive: the last outputs are at n_ticks * tick_s).

        What `publish` does for every output, with each node's `tick` and its subscribers'
        `receive` looked up once for the run rather than once a message."""
        schedule = [(node.period_ticks, node.tick) for node in self.nodes]
        receivers = {topic: tuple(n.receive for n in subs) for topic, subs in self._subscribers.items()}
        recorder, tick_s = self.recorder, self.tick_s
        for k in range(n_ticks + 1):
            t = k * tick_s
            for period, tick in schedule:
                if k % period == 0:
                    for topic, out in tick(t).items():
                        to = receivers.get(topic, ())
                        for msg in out if isinstance(out, list) else (out,):
                            for receive in to:
                                receive(topic, msg)
                            if recorder is not None:
                                recorder(topic, msg)
            if progress is not None:
                progress(k, n_ticks)
