"""The common start of a realtime run whose nodes were started by hand (`vshp node NAME
--clock realtime` per node, no launcher's "GO <t0>" line; docs/architecture.md §4).

The run's time master, the plant simulator (config.TICK_NODE), picks the start once its
peers are matched, t0 = now + REALTIME_START_DELAY_S (a wall-clock epoch time, the only clock
processes share), and publishes it on START_TOPIC: RELIABLE, TRANSIENT_LOCAL, so a node that
comes later still gets it. Every other node waits for it after its own discovery (at most its
discovery timeout), so all of them step on one timeline, as under the launcher. Only a node
with no plant in its run starts on its own clock; then each input's first message gives the
producer's offset, which the stamp admission and the staleness checks apply (binding.py).

The topic is hidden (`/_vshp/...`: ROS 2 tools list it only with --include-hidden-topics); a
sample is JSON in a std_msgs/String: {"run_id", "namespace", "t0"}. A node takes only the
start of its own run id and namespace, from a writer of its run (schedule.trusted_run).
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from ...config import TICK_NODE
from ..schedule import trusted_run
from ..timeouts import REALTIME_START_DELAY_S

START_TOPIC = "/_vshp/run_start"
START_TYPE = "std_msgs/msg/String"
#: a node waits for the start this much longer than its discovery timeout
START_WAIT_MARGIN_S = 30.0
log = logging.getLogger("vshp_ros.dds")


def _payload(schedule: Any, t0: float) -> Any:
    from ... import messages as m

    text = json.dumps({"run_id": schedule.run_id, "namespace": schedule.namespace, "t0": t0})
    return m.msg_class(START_TYPE)(data=text)


def publish_start(participant: Any, schedule: Any, t0: float) -> Any:
    """The start writer (keep it: it serves late joiners while it exists)."""
    writer = participant.writer(START_TOPIC, START_TYPE, "latched")
    writer.publish(_payload(schedule, t0))
    return writer


def start_of(data: bytes, schedule: Any) -> float | None:
    """t0 of a start sample, if it is this run's (id and namespace); else None."""
    from ... import messages as m

    try:
        body = json.loads(m.deserialize(data, START_TYPE).data)
        if body.get("run_id") != schedule.run_id or body.get("namespace") != schedule.namespace:
            return None
        t0 = float(body["t0"])
    except (ValueError, TypeError, KeyError, AttributeError):
        return None
    return t0 if t0 == t0 and t0 > 0 else None


def wait_start(participant: Any, schedule: Any, timeout_s: float, stopping: Any = lambda: False) -> float | None:
    """The run's start from its time master, waiting at most `timeout_s` (None: none came)."""
    reader = participant.reader(START_TOPIC, START_TYPE, "latched", wait=False)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stopping():
        for data, info in reader.take_cdr():
            if trusted_run(reader.writer_run(info), schedule.run_id):
                t0 = start_of(data, schedule)
                if t0 is not None:
                    return t0
        time.sleep(0.02)
    return None


def hand_start(runner: Any, timeout_s: float) -> tuple[float, bool]:
    """(t0 epoch, common) for a realtime node started by hand: the plant picks and publishes
    the start; the others wait for it. common False: no start came (no plant in the run)."""
    schedule = runner.schedule
    in_run = TICK_NODE in [s.name for s in schedule.nodes]
    if runner.node.name == TICK_NODE:
        t0 = time.time() + REALTIME_START_DELAY_S
        runner.start_writer = publish_start(runner.participant, schedule, t0)
        return t0, True
    if in_run:  # the plant may itself wait up to its discovery timeout for its peers
        t0 = wait_start(runner.participant, schedule, timeout_s + START_WAIT_MARGIN_S, lambda: runner.stopping)
        if t0 is not None:
            return t0, True
        log.warning("%s: no start from %s within %.0f s; starting on this node's own clock (each producer's "
                    "offset learnt from its first message)", runner.node.name, TICK_NODE,
                    timeout_s + START_WAIT_MARGIN_S)
    return time.time(), False
