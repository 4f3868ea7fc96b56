"""The run's trust rule (schedule.trusted_run) on rclpy, from the ROS 2 graph.

rclpy hands a subscription callback no writer identity (its MessageInfo has no publisher GID
and there is no USER_DATA), so the run a message's writer belongs to comes from the graph:
- every process of a launched run (a run id: `vshp run --backend rclpy`) is in enclave
  `/vshp_run/r<run id>` (`run_enclave`), ROS 2's one per-participant announcement (with
  SROS2 the enclave is the security one, and DDS authentication and permissions keep the
  writers of other runs out, so only the names below are checked);
- a publisher on an input is of the run if its node is a producer of that topic in the run's
  schedule, in this node's namespace, in the run's enclave.

While an input has a matched publisher outside the run its messages cannot be told apart:
every one is handed to the binding core as the foreign writer's, so it is rejected as
"foreign", counted and warned about, and the node holds its safe outputs as on a stale input
(docs/architecture.md §4). While the graph does not name every matched publisher yet (DDS
matches a writer before its node's announcement arrives), nothing is known of the writer:
the input's messages are held, in arrival order, and handed on with the verdict once the
graph names them all (`receive`, `release`). Held at most HOLD_S (or HOLD_MAX messages): a
writer the graph never names (a bare DDS writer has no ROS node), or one that leaves before
it is named, is foreign. A node without a run id (`ros2 run`, `ros2 launch`) trusts its
domain and namespace, as every ROS 2 node does. Imports no rclpy: it asks the node it is given.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from ..schedule import Schedule

RUN_ENCLAVE_ROOT = "/vshp_run"
#: a verdict that some writer is outside the run is asked again after this long (seconds):
#: the graph may name a publisher of the run a little after DDS has matched it
RECHECK_S = 0.05
#: while the graph does not name every matched publisher, it is asked at most this often (s)
PENDING_RECHECK_S = 0.005
#: a message whose writer the graph does not name is held at most this long (s; below the
#: sync clock's timeout, config/transport.yaml) and at most HOLD_MAX per input, then foreign
HOLD_S = 5.0
HOLD_MAX = 256
#: the names rmw gives an endpoint whose participant has announced no node (yet)
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
UNKNOWN_NAMESPACE = "_NODE_NAMESPACE_UNKNOWN_"

Writer = tuple[str | None, str]  # (the run id the writer announces, its description)
#: what the node does with a message once its writer is known: handle(topic, data, writer)
Handler = Callable[[str, Any, Writer], None]


def run_enclave(run_id: str) -> str:
    """The enclave every process of run `run_id` is started in (unsecured runs)."""
    return f"{RUN_ENCLAVE_ROOT}/r{run_id}"


def run_of_enclave(enclave: str | None) -> str | None:
    """The run id an enclave announces, or None."""
    prefix = RUN_ENCLAVE_ROOT + "/r"
    return enclave[len(prefix):] if enclave and enclave.startswith(prefix) else None


class _Held:
    """The messages of one input held while the graph does not name every writer."""

    def __init__(self, subscription: Any, handle: Handler):
        self.subscription, self.handle = subscription, handle
        self.queue: deque = deque()  # [data, arrival (monotonic), matched count at arrival]


class GraphTrust:
    """Per input topic: the run its matched writers announce, as `Inputs.offer` takes it."""

    def __init__(self, ros_node: Any, schedule: Schedule, secure: bool, namespace: str | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.ros, self.schedule = ros_node, schedule
        self.namespace = namespace  # the producers' namespace; default: the asking node's
        self.run_id = schedule.run_id
        self.enclave = None if secure or not self.run_id else run_enclave(self.run_id)
        self.clock = clock
        # topic -> (matched publisher count, time, verdict: a Writer, or None while pending)
        self._verdicts: dict[str, tuple[int, float, Writer | None]] = {}
        self._held: dict[str, _Held] = {}

    # -- messages ---------------------------------------------------------------------------
    def receive(self, topic: str, subscription: Any, data: Any, handle: Handler) -> None:
        """A message arrived on input `topic`: `handle(topic, data, writer)` it now if the
        graph names every matched writer, else hold it until it does (in arrival order)."""
        held = self._held.get(topic)
        if held is None and not self.run_id:
            handle(topic, data, (None, "domain"))
            return
        count = subscription.get_publisher_count()
        verdict = self._verdict(topic, subscription, count)
        if held is not None:
            self._decide(topic, held, verdict, count)
            held = self._held.get(topic)
        if held is None and verdict is not None:
            handle(topic, data, verdict)
            return
        if held is None:
            held = self._held[topic] = _Held(subscription, handle)
        held.queue.append([data, self.clock(), count])
        while len(held.queue) > HOLD_MAX:  # bounded: the oldest is foreign
            old, _, _ = held.queue.popleft()
            handle(topic, old, (None, f"one of {count} matched publishers the graph did not name "
                                      f"({HOLD_MAX} messages held)"))

    def release(self) -> None:
        """Ask the graph again for the held messages (the node's watch timer calls it)."""
        for topic, held in list(self._held.items()):
            count = held.subscription.get_publisher_count()
            self._decide(topic, held, self._verdict(topic, held.subscription, count), count)

    @property
    def holding(self) -> int:
        """How many messages are held, over all inputs."""
        return sum(len(h.queue) for h in self._held.values())

    def _decide(self, topic: str, held: _Held, verdict: Writer | None, count: int) -> None:
        """Hand on, in order, the held messages whose writer is now known: the graph's verdict
        (every writer named), or foreign once held too long or once a writer left since it
        arrived (its writer may be the one that left, never named)."""
        now = self.clock()
        queue = held.queue
        for entry in queue:
            if count < entry[2]:
                entry[2] = -1  # some writer matched at its arrival has gone
        while queue:
            data, since, matched = queue[0]
            if matched < 0:
                writer: Writer = (None, "a matched publisher that left before the graph named it")
            elif verdict is not None:
                writer = verdict
            elif now - since >= HOLD_S:
                writer = (None, f"one of {count} matched publishers the graph did not name in {HOLD_S:g} s")
            else:
                break
            queue.popleft()
            held.handle(topic, data, writer)
        if not queue:
            del self._held[topic]

    # -- the graph --------------------------------------------------------------------------
    def writer_of(self, topic: str, subscription: Any) -> Writer | None:
        """(run id, writer) of the messages now arriving on input `topic`: this run's id if
        every matched publisher is of the run, else the first foreign one's; None while the
        graph does not name every matched publisher (nothing is known of the writer yet)."""
        if not self.run_id:
            return None, "domain"
        return self._verdict(topic, subscription, subscription.get_publisher_count())

    def _verdict(self, topic: str, subscription: Any, count: int) -> Writer | None:
        cached = self._verdicts.get(topic)
        now = self.clock()
        if cached is not None and cached[0] == count:
            verdict = cached[2]
            if verdict is not None and verdict[0] == self.run_id and verdict[1] == "run":
                return verdict
            if now - cached[1] < (RECHECK_S if verdict is not None else PENDING_RECHECK_S):
                return verdict
        verdict = self._check(topic, subscription.topic_name, count)
        self._verdicts[topic] = (count, now, verdict)
        return verdict

    def _check(self, topic: str, wire: str, count: int) -> Writer | None:
        infos = self.ros.get_publishers_info_by_topic(wire)
        producers = {s.name for s in self.schedule.producers(topic)}
        if not producers:  # a topic every node of the run publishes (/diagnostics), none of the schedule's
            producers = {s.name for s in self.schedule.nodes}
        namespace = self.namespace or self.ros.get_namespace()
        # (namespace, name) -> the enclaves of every node so named: a name may be taken twice
        # (a node of another process, or one left over in a process that has not ended)
        enclaves: dict[tuple[str, str], list[str]] = {}
        if self.enclave is not None:
            for name, ns, enc in self.ros.get_node_names_and_namespaces_with_enclaves():
                enclaves.setdefault((ns, name), []).append(enc)
        unnamed = len(infos) < count  # matched by DDS, not (yet) in the graph
        ours: dict[tuple[str, str], int] = {}  # publishers per node name of the run's enclave
        for info in infos:
            if info.node_name == UNKNOWN_NODE or info.node_namespace == UNKNOWN_NAMESPACE:
                unnamed = True  # its participant has announced no node (yet)
                continue
            who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            if info.node_name not in producers or info.node_namespace != namespace:
                return None, f"{who} (no producer of {topic} in this run)"
            if self.enclave is not None:
                key = (info.node_namespace, info.node_name)
                found = enclaves.get(key, [])
                if not found:
                    unnamed = True  # the node's enclave not (yet) known
                elif self.enclave not in found:
                    return run_of_enclave(found[0]), f"{who} (enclave {found[0]})"
                else:
                    ours[key] = ours.get(key, 0) + 1
                    if ours[key] > found.count(self.enclave):  # one publisher per node: a namesake publishes
                        other = next((e for e in found if e != self.enclave), None)
                        return run_of_enclave(other), f"{who} (enclave {other}, beside the run's)"
        return None if unnamed else (self.run_id, "run")
