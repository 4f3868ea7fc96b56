"""The recorder process: subscribes to every topic of a run and writes the rosbag2 bag
(vshp_ros.bag.BagWriter: version 9, MCAP, QoS and message definitions embedded).

Lossless: every reader is KEEP_ALL (reliable where the writer is; /clock is best effort by
ROS convention), and samples are stored as the CDR bytes that came over the wire. Only
samples of the run's own writers are recorded (the trust rule of transport/schedule.py);
foreign ones are counted in the report, and so are samples of the run's writers whose
stamp breaks the sequence (`_stamp_ok`: older than the newest recorded on that topic, or more
than RECORDER_LEAD_S ahead of everything recorded), which a spoofer with the run's id could
send; on a topic with one producer the order is per writer, and a second writer claiming the
run is kept apart (writers.py: TOPIC/second_writer_N, reported under "writers"). The bag is
flushed (MCAP chunk closed) at least every `flush_s`, so a SIGKILL loses at most that much;
topics are recorded under their names on the wire (the run's namespace). The bag's
timestamps are the messages' header stamps (simulation time), as `ros2 bag record
--use-sim-time` would give. The recorder is a ROS node too (`/vshp_recorder` on
ros_discovery_info).

    python -m vshp_ros.transport.dds.recorder --out RUN/bag --spec RUN/run.json \
        [--control stdin] [--report RUN/logs/recorder.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ...bag import BagWriter, stamp_from_cdr
from ..diagnostics import ENDPOINT as DIAGNOSTICS
from ..schedule import Schedule, trusted_run
from .node_main import _status
from .participant import RawReader, RosParticipant
from .runner import _cpu_s
from .writers import WriterWatch, second_topic

NAME = "vshp_recorder"
#: a stamp this far (simulated seconds) ahead of the newest one recorded is not the run's
RECORDER_LEAD_S = 10.0
log = logging.getLogger("vshp_ros.recorder")


class BagRecorder:
    def __init__(self, out: Path, schedule: Schedule, participant: RosParticipant | None = None,
                 batch_s: float = 0.02, flush_s: float = 0.5, clock: str = "realtime",
                 noted: dict[str, str] | None = None):

        self.schedule = schedule
        ns = "/" if schedule.namespace == "/vshp" else schedule.namespace
        self.participant = participant or RosParticipant(NAME, ns, run_id=schedule.run_id)
        self.topics = [*schedule.topics(), DIAGNOSTICS]  # the run's topics and every node's /diagnostics
        wire = schedule.wire
        # sync: every writer of the run is reliable (/clock too), so the recorder is lossless
        reliable = True if clock == "sync" else None
        self.readers: list[RawReader] = [self.participant.reader(wire(topic), typename, qos, keep_all=True, wait=False,
                                                                 reliable=reliable)
                                         for topic, typename, qos in self.topics]
        self._canonical = {wire(topic): topic for topic, _, _ in self.topics}
        self.participant.announce()
        self.writer = BagWriter(out, [(wire(topic), typename, qos) for topic, typename, qos in self.topics],
                                custom_data={"vshp_ros.run_id": schedule.run_id,
                                             "vshp_ros.namespace": schedule.namespace, **(noted or {})})
        self.counts = {topic: 0 for topic, _, _ in self.topics}
        self.foreign = {topic: 0 for topic, _, _ in self.topics}
        self.rejected: dict[str, dict[str, int]] = {}
        self._newest: dict[str, int] = {}
        self._newest_any = 0
        self._latched = {topic for topic, _, qos in self.topics if qos == "latched"}
        self._single = {topic for topic, _, _ in self.topics if len(schedule.producers(topic)) == 1}
        self.watch = WriterWatch()
        self.stop_event = threading.Event()
        self.batch_s, self.flush_s = batch_s, flush_s
        self._flushed = time.monotonic()
        self.closed = False

    def expected(self) -> dict[Any, int]:
        producers = {r: len(self.schedule.producers(self._canonical[r.ros_topic])) for r in self.readers}
        return {r: n for r, n in producers.items() if n}

    def seed_writers(self) -> None:
        """Each one-producer topic's own writer: the one run writer matched at the start."""
        for r in self.readers:
            topic = self._canonical[r.ros_topic]
            if topic in self._single and len(own := r.run_writers()) == 1:
                self.watch.seed(topic, next(iter(own)))

    def run(self) -> None:
        """Record until asked to stop; then take what is still waiting."""
        while not self.stop_event.wait(self.batch_s):  # in batches: waking per sample costs CPU
            self._record()
            if time.monotonic() - self._flushed >= self.flush_s:
                self.writer.flush()
                self._flushed = time.monotonic()
        quiet = 0
        while quiet < 3:  # the last samples may still be on their way
            quiet = quiet + 1 if self._record() == 0 else 0
            time.sleep(0.02)

    def _record(self) -> int:
        n = 0
        run_id = self.schedule.run_id
        for r in self.readers:
            samples = r.take_cdr()
            topic = self._canonical[r.ros_topic]
            for data, info in samples:
                if not trusted_run(r.writer_run(info), run_id):
                    if self.foreign[topic] == 0:
                        log.warning("not recording %s from writer %s outside this run (run %r)", r.ros_topic,
                                    r.writer_guids.get(info.publication_handle, "unknown"), r.writer_run(info))
                    self.foreign[topic] += 1
                    continue
                stamp = stamp_from_cdr(data)
                channel = self._channel(r, topic, info)
                problem = self._stamp_problem(topic, stamp, channel)
                if problem is not None:
                    by = self.rejected.setdefault(topic, {})
                    if not by:
                        log.warning("not recording %s stamped %.3f s (%s)", r.ros_topic, stamp * 1e-9, problem)
                    by[problem] = by.get(problem, 0) + 1
                    continue
                self.writer.write(channel, stamp, data)
                if channel == r.ros_topic:
                    self.counts[topic] += 1
            n += len(samples)
        return n

    def _channel(self, r: RawReader, topic: str, info: Any) -> str:
        """Where a trusted sample goes: its topic, or, on a topic with one producer, a second
        writer's own topic (writers.py: the run's messages are never mixed with, or dropped
        for, those of another writer claiming the run)."""
        if topic not in self._single:
            return r.ros_topic
        guid = r.writer_guids.get(info.publication_handle, "unknown")
        index = self.watch.classify(topic, guid, time.monotonic(), lambda own: own in r.run_writers())
        if index == 0:
            return r.ros_topic
        name = second_topic(r.ros_topic, index)
        if self.watch.first_message(topic, guid):
            self.writer.add_topic(name, r.ros_type, r.profile)
            log.warning("a second writer claims this run on %s, which has one producer: writer %s; its "
                        "messages are recorded on %s", r.ros_topic, guid, name)
        return name

    def _stamp_problem(self, topic: str, stamp: int, channel: str | None = None) -> str | None:
        """A run's writer publishes a topic in stamp order (ticks), never far ahead of the
        rest of the run: 'out_of_order' / 'future' otherwise (None: record it). The order is
        per writer on a topic with one producer (`channel`), so another writer's stamps never
        make the run's own messages out of order."""
        key = channel or topic
        newest = self._newest.get(key)
        if stamp > self._newest_any + int(RECORDER_LEAD_S * 1e9):
            return "future"
        if newest is not None and topic in self._single and (
                stamp < newest or (stamp == newest and topic not in self._latched)):
            return "out_of_order"
        self._newest[key] = stamp if newest is None else max(newest, stamp)
        self._newest_any = max(self._newest_any, stamp)
        return None

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.writer.close()
            self.participant.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vshp_ros.transport.dds.recorder")
    p.add_argument("--out", required=True, help="bag folder to create")
    p.add_argument("--spec", help="the run spec (RUN/run.json): the run's nodes, topics, clock, run id")
    p.add_argument("--schedule", help="schedule JSON (the run's nodes and topics), without --spec")
    p.add_argument("--control", choices=("none", "stdin"), default="none",
                   help="stdin: stop on 'STOP' or when stdin closes")
    p.add_argument("--report", help="write per-topic counts as JSON here on exit")
    p.add_argument("--discovery-timeout", type=float, default=30.0)
    p.add_argument("--clock", choices=("sync", "realtime"),
                   help="the run's clock (default: the spec's, else realtime): sync runs send /clock reliably, "
                        "and the recorder reads it so")
    p.add_argument("--flush-s", type=float, default=0.5,
                   help="flush the bag at least this often (default 0.5 s: a SIGKILL loses at most that)")
    p.add_argument("--nice", type=int, default=10, help="lower the recorder's CPU priority by this (default 10)")
    args = p.parse_args(argv)
    if (args.spec is None) == (args.schedule is None):
        p.error("give one of --spec or --schedule")
    if args.spec:
        from ..spec import RunSpec

        spec = RunSpec.read(Path(args.spec))
        schedule, clock = spec.schedule, args.clock or spec.clock
        noted = spec.notes()
    else:
        schedule, clock, noted = Schedule.read(Path(args.schedule)), args.clock or "realtime", {}
    logging.basicConfig(level=logging.INFO, format=f"[%(levelname)s] {NAME}: %(message)s", stream=sys.stderr)
    if args.nice:
        with contextlib.suppress(OSError):  # the recorder must keep up, not compete with the loop
            os.nice(args.nice)
    rec = BagRecorder(Path(args.out), schedule, flush_s=args.flush_s, clock=clock, noted=noted)

    def stop(*_a: Any) -> None:
        rec.stop_event.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if args.control == "stdin":
        def control() -> None:
            for line in sys.stdin:
                if line.strip() == "STOP":
                    break
            stop()
        threading.Thread(target=control, daemon=True).start()
    try:
        short = rec.participant.wait_matched(rec.expected(), args.discovery_timeout)
        if short:
            log.warning("recording without all producers after %.0f s: %s", args.discovery_timeout, "; ".join(short))
        rec.seed_writers()
        _status("VSHP_READY " + json.dumps({"node": NAME, "unmatched": short}))
        rec.run()
    finally:
        rec.close()
        if args.report:
            Path(args.report).write_text(json.dumps({"node": NAME, "recorded": rec.counts,
                                                      "foreign": {t: n for t, n in rec.foreign.items() if n},
                                                      "rejected": rec.rejected,
                                                      "writers": rec.watch.report(),
                                                      "cpu_s": _cpu_s()}, indent=1))
    _status("VSHP_DONE " + json.dumps({"node": NAME}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
