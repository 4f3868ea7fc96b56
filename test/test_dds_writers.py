"""A writer of the run that has already left stays trusted (issue 17 item 7): a reader knows
every writer's run from its match on, for the whole run. Seen in short sync runs: the MPC
finished and left before the Kalman filter took its setpoints, which were then rejected as
"foreign" ("writer unknown") and the run failed on the sync timeout that followed.
(cyclonedds is loaded only in the child processes, test_dds_support.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from test_dds_support import REPO, dds_env

READER = """
import json, time
from vshp_ros import messages as m
from vshp_ros.transport.dds.participant import RosParticipant
p = RosParticipant("reader", "/", run_id="run42")
r = p.reader("/vshp/setpoints", m.SETPOINTS, "data", depth=1000, wait=False)
deadline = time.monotonic() + 60
while r.matched() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
print("MATCHED", flush=True)
input()  # the writer has published and left
got = []
deadline = time.monotonic() + 30
while not got and time.monotonic() < deadline:
    got = r.take_cdr()
    time.sleep(0.01)
print(json.dumps([r.writer_run(info) for _, info in got]), flush=True)
p.close()
"""

WRITER = """
import time
from vshp_ros import messages as m
from vshp_ros.transport.dds.participant import RosParticipant
p = RosParticipant("writer", "/", run_id="run42")
w = p.writer("/vshp/setpoints", m.SETPOINTS, "data", keep_all=True, reliable=True)
deadline = time.monotonic() + 60
while w.matched() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
w.publish(m.make(m.SETPOINTS, 0.0, p_g_ref=0.8, g_ref=0.8, source="mpc"))
assert w.wait_for_acks(10.0)
p.close()
"""


def test_a_writer_that_left_is_still_known_as_the_runs():
    env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
    reader = subprocess.Popen([sys.executable, "-c", READER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env)
    try:
        writer = subprocess.Popen([sys.executable, "-c", WRITER], env=env, stderr=subprocess.PIPE, text=True)
        assert reader.stdout.readline().strip() == "MATCHED"
        assert writer.wait(timeout=90) == 0, writer.stderr.read()  # published, acknowledged, gone
        out, err = reader.communicate("\n", timeout=90)
    finally:
        for proc in (reader, writer):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert json.loads(out.strip().splitlines()[-1]) == ["run42"], err


def test_instance_handles_are_compared_unsigned():
    # cyclonedds-python gives a handle signed from get_matched_publications and unsigned in
    # SampleInfo; both must name the same writer (the cause of the "writer unknown" above)
    code = ("from vshp_ros.transport.dds.participant import _handle; "
            "print(_handle(-3034789763445918401), _handle(15411954310263633215), _handle(7))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert res.stdout.split() == ["15411954310263633215", "15411954310263633215", "7"], res.stderr


def test_a_writer_first_seen_without_its_run_is_looked_up_again_while_matched():
    # the likely path of a CI failure of the test above ([None]): the first lookup of a matched
    # writer gave no run (its USER_DATA not there yet) and that None was kept for good
    code = """
import json
from types import SimpleNamespace
from cyclonedds.core import Policy
from vshp_ros.transport.dds.participant import _GONE, _matched_runs
def endpoint(user_data):
    qos = {Policy.Userdata: SimpleNamespace(data=user_data)} if user_data else {}
    return SimpleNamespace(qos=qos, key="guid-7")
answers = [endpoint(None), endpoint(b"vshp_run=run42;")]  # no run yet, then the run
lookups = []
def lookup(h):
    lookups.append(h)
    return answers.pop(0)
cache, guids = {}, {}
seen = [_matched_runs([7], lookup, cache, guids)[0][1] for _ in range(4)]
print(json.dumps([None if r is _GONE else r for r in seen] + [len(lookups), guids[7]]))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    # None at first, the run once it is there, and then kept without asking again
    assert json.loads(res.stdout.strip().splitlines()[-1]) == [None, "run42", "run42", "run42", 2, "guid-7"], \
        res.stderr
