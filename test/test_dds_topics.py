"""Integration over the real DDS topics, from a separate process (a spawned probe): the plant
answers setpoints, the VSG answers frequency, the whole loop's outputs arrive by name and type
with plausible values, ros_discovery_info lists the nodes with their endpoints, and a NaN
injected on a topic is rejected while the loop carries on."""

from __future__ import annotations

import math
import threading

import pytest
from test_dds_support import Background, NodeProcess, dds_environment, in_child

from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.transport.dds.names import dds_type
from vshp_ros.transport.diagnostics import TOPIC as DIAGNOSTICS

PROBE = "vshp_ros.transport.dds.probe"


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env


@pytest.fixture
def node(tmp_path):
    started: list[NodeProcess] = []

    def start(name: str, *args: str) -> NodeProcess:
        p = NodeProcess(name, tmp_path, *args)
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()


def test_plant_answers_setpoints(node):
    plant = node("plant_simulator", "--scenario", "steady-open-loop", "--clock", "realtime", "--duration", "30",
                 "--discovery-timeout", "0")
    plant.wait_ready()
    res = in_child(f"{PROBE}.stimulus", topics.SETPOINTS, {"g_ref": 0.5, "p_g_ref": 0.8, "source": "test"},
                   topics.MEASUREMENT, "g", 1.0, 0.01, 30.0, "")  # run id "": a lone node's
    g0 = res["before"][-1]
    assert 0.5 < g0 < 1.0
    assert res["after"], "no measurement while driven"
    assert res["after"][-1] < g0 - 0.05  # the guide vane closes towards g_ref = 0.5 (servo T_G 0.2 s)
    assert res["after"][-1] > 0.5 - 1e-6


def test_vsg_answers_frequency(node):
    vsg = node("vsg_controller", "--scenario", "load-step-1pct", "--clock", "realtime", "--duration", "30",
               "--discovery-timeout", "0")
    vsg.wait_ready()
    res = in_child(f"{PROBE}.stimulus", topics.FREQUENCY, {"delta_f": 0.001, "rocof": 0.0},
                   topics.VSG_COMMAND, "p_g_cmd", 0.5, 0.01, 30.0, "")
    assert res["before"][-1] == pytest.approx(0.8)  # P_g0 without frequency input
    assert res["after"][-1] == pytest.approx(0.8 - 100 * 0.001, abs=1e-9)  # droop 1 %: k_p = 100


def loop_probe() -> dict:
    """In the probe process, while the whole loop runs: the graph, one sample of every topic
    (by name and type), then NaN injected on the VSG's frequency input."""
    from vshp_ros.transport.dds import probe

    expect = ["/plant_simulator", "/pll_estimator", "/kalman_filter", "/mpc_controller", "/vsg_controller",
              "/vshp_recorder"]
    graph = probe.graph(settle_s=0.5, expect=expect, timeout_s=60.0)
    samples = {t: probe.echo(t, count=2, timeout_s=20.0) for t in probe.TOPIC_TYPES if t != topics.EVENTS}
    nan = probe.publish(topics.FREQUENCY, {"delta_f": math.nan, "rocof": 0.0}, count=5, period_s=0.05,
                        stamp_from=topics.MEASUREMENT, min_matched=2)
    after = probe.echo(topics.VSG_COMMAND, count=20, timeout_s=20.0)
    return {"graph": graph, "samples": samples, "nan_sent": nan, "after": after}


def test_whole_loop_over_topics(tmp_path):
    result: dict = {}

    def orchestrate() -> None:
        try:
            result["run"] = run(RunRequest("load-step-1pct", tmp_path / "rt", backend="dds", clock="realtime",
                                           duration_s=12.0, plots=False))
        except BaseException as err:
            result["error"] = err

    probe = Background(f"{__name__}.loop_probe")
    thread = threading.Thread(target=orchestrate)
    thread.start()
    try:
        seen = probe.result(timeout_s=120.0)
    finally:
        thread.join(180.0)
    assert not thread.is_alive(), "the run did not end"
    assert "error" not in result, result.get("error")
    res = result["run"]

    # ros_discovery_info: every node with exactly its endpoints
    scenario, cfg = resolve("load-step-1pct")
    nodes = {f"/{n.name}": n for n in create_nodes(cfg, scenario)}
    graph = seen["graph"]["nodes"]
    for name, n in nodes.items():
        # its outputs, and /diagnostics, which every node publishes (transport/diagnostics.py)
        assert graph[name]["publishers"] == sorted({*(p.topic for p in n.outputs), DIAGNOSTICS}), name
        assert graph[name]["subscribers"] == sorted(p.topic for p in n.inputs), name
    assert "/vshp_recorder" in graph

    # by name and type, as a ROS 2 peer sees them, with the ROS USER_DATA
    eps = seen["graph"]["endpoints"]
    pubs = {(e["topic"], e["type"]) for e in eps["publications"]}
    for n in nodes.values():
        for p in n.outputs:
            assert ("rt" + p.topic, dds_type(p.msg_type)) in pubs
    odd = [e for e in eps["publications"] + eps["subscriptions"]
           if not e["topic"].startswith("DCPS") and not e["user_data"].startswith("typehash=RIHS01_")]
    assert not odd, odd
    ours = {e["participant"] for e in eps["publications"]}
    run_id = res.metrics["transport"]["run_id"]
    assert {p["user_data"] for p in eps["participants"] if p["key"] in ours} == {f"enclave=/;vshp_run={run_id};"}

    # plausible values on every topic, XCDR1 on the wire
    s = seen["samples"]
    assert all(len(v) == 2 and v[0]["_bytes_hex"] == "00010000" for v in s.values()), {k: len(v) for k, v in s.items()}
    meas = s[topics.MEASUREMENT][-1]
    assert 0.05 < meas["g"] < 1.3 and 0.9 < meas["omega"] < 1.1 and 0.0 <= meas["p_g"] <= 1.0
    assert abs(s[topics.FREQUENCY][-1]["delta_f"]) < 0.02
    assert s[topics.SETPOINTS][-1]["source"] in ("mpc", "fallback")
    assert 0.0 <= s[topics.VSG_COMMAND][-1]["p_g_cmd"] <= 1.0
    assert s[topics.MPC_DIAGNOSTICS][-1]["solver"] in ("daqp", "osqp")
    assert len(s[topics.KALMAN][-1]["covariance"]) == 16

    # the NaNs were rejected by the VSG, counted, and the loop went on with finite commands
    vsg = res.metrics["nodes"]["vsg_controller"]
    assert vsg["inputs"][topics.FREQUENCY]["rejected"] == seen["nan_sent"] == 5
    assert res.metrics["transport"]["rejected"]["vsg_controller"] == 5
    assert len(seen["after"]) == 20 and all(math.isfinite(x["p_g_cmd"]) for x in seen["after"])
    ts = res.timeseries
    assert all(math.isfinite(v) for v in ts["p_g_cmd"]) and all(math.isfinite(v) for v in ts["delta_f"])
    t = res.metrics["transport"]
    assert res.metrics["clock"] == "realtime" and t["realtime_factor"] == 1.0
    assert set(t["missed_deadlines"]) == set(n.strip("/") for n in nodes)
    assert t["measurement_latency_ms"]["p99_worst_consumer"] > 0
    assert set(t["stale_steps"]) == set(n.strip("/") for n in nodes)
