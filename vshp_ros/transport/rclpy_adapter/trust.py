"""The run's trust rule (schedule.trusted_run) on rclpy, from the ROS 2 graph.

rclpy hands a subscription callback no writer identity (its MessageInfo has no publisher GID
and there is no USER_DATA), so the run a message's writer belongs to comes from the graph:
- every process of a launched run (a run id: `vshp run --backend rclpy`) is in enclave
  `/vshp_run/r<run id>` (`run_enclave`), ROS 2's one per-participant announcement (with
  SROS2 the enclave is the security one, and DDS authentication and permissions keep the
  writers of other runs out, so only the names below are checked);
- a publisher on an input is of the run if its node is a producer of that topic in the run's
  schedule, in this node's namespace, in the run's enclave.

While an input has a matched publisher outside the run, or one the graph does not name yet
(a bare DDS writer has no ROS node), its messages cannot be told apart: every one is handed
to the binding core as the foreign writer's, so it is rejected as "foreign", counted and
warned about, and the node holds its safe outputs as on a stale input (docs/architecture.md
§4). A node without a run id (`ros2 run`, `ros2 launch`) trusts its domain and namespace, as
every ROS 2 node does. Imports no rclpy: it asks the node it is given.
"""

from __future__ import annotations

import time
from typing import Any

from ..schedule import Schedule

RUN_ENCLAVE_ROOT = "/vshp_run"
#: a verdict that some writer is outside the run is asked again after this long (seconds):
#: the graph may name a publisher of the run a little after DDS has matched it
RECHECK_S = 0.05


def run_enclave(run_id: str) -> str:
    """The enclave every process of run `run_id` is started in (unsecured runs)."""
    return f"{RUN_ENCLAVE_ROOT}/r{run_id}"


def run_of_enclave(enclave: str | None) -> str | None:
    """The run id an enclave announces, or None."""
    prefix = RUN_ENCLAVE_ROOT + "/r"
    return enclave[len(prefix):] if enclave and enclave.startswith(prefix) else None


class GraphTrust:
    """Per input topic: the run its matched writers announce, as `Inputs.offer` takes it."""

    def __init__(self, ros_node: Any, schedule: Schedule, secure: bool, namespace: str | None = None):
        self.ros, self.schedule = ros_node, schedule
        self.namespace = namespace  # the producers' namespace; default: the asking node's
        self.run_id = schedule.run_id
        self.enclave = None if secure or not self.run_id else run_enclave(self.run_id)
        # topic -> (matched publisher count, monotonic time, writer run, writer description)
        self._verdicts: dict[str, tuple[int, float, str | None, str]] = {}

    def writer_of(self, topic: str, subscription: Any) -> tuple[str | None, str]:
        """(run id, writer) of the messages now arriving on input `topic`: this run's id if
        every matched publisher is of the run, else the first foreign one's."""
        if not self.run_id:
            return None, "domain"
        count = subscription.get_publisher_count()
        cached = self._verdicts.get(topic)
        if cached is not None and cached[0] == count and (
                cached[2] == self.run_id or time.monotonic() - cached[1] < RECHECK_S):
            return cached[2], cached[3]
        run, writer = self._check(topic, subscription.topic_name, count)
        self._verdicts[topic] = (count, time.monotonic(), run, writer)
        return run, writer

    def _check(self, topic: str, wire: str, count: int) -> tuple[str | None, str]:
        infos = self.ros.get_publishers_info_by_topic(wire)
        producers = {s.name for s in self.schedule.producers(topic)}
        if not producers:  # a topic every node of the run publishes (/diagnostics), none of the schedule's
            producers = {s.name for s in self.schedule.nodes}
        namespace = self.namespace or self.ros.get_namespace()
        enclaves = {(ns, name): enc for name, ns, enc in self.ros.get_node_names_and_namespaces_with_enclaves()} \
            if self.enclave is not None else {}
        for info in infos:
            who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            if info.node_name not in producers or info.node_namespace != namespace:
                return None, f"{who} (no producer of {topic} in this run)"
            if self.enclave is not None:
                enclave = enclaves.get((info.node_namespace, info.node_name))
                if enclave != self.enclave:
                    return run_of_enclave(enclave), f"{who} (enclave {enclave})"
        if len(infos) < count:  # matched by DDS, not (yet) named by the graph
            return None, f"one of {count} matched publishers the graph does not name"
        return self.run_id, "run"
