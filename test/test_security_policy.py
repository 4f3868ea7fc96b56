"""The SROS2 policy and the checks of a secured run, without ROS (transport/rclpy_adapter/
security.py). The secured runs themselves are in test/test_rclpy_secure.py (ROS job)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from vshp_ros.config import resolve
from vshp_ros.errors import InputError
from vshp_ros.nodes import base
from vshp_ros.transport.rclpy_adapter import security
from vshp_ros.transport.spec import build_spec

HAVE_SROS2 = importlib.util.find_spec("sros2") is not None


def rules(xml: str) -> dict[str, dict[str, set[str]]]:
    """enclave -> {"publish"|"subscribe"|"reply": names} over all of its profiles."""
    out: dict[str, dict[str, set[str]]] = {}
    for enclave in ET.fromstring(xml).iter("enclave"):
        got = out.setdefault(enclave.get("path"), {"publish": set(), "subscribe": set(), "reply": set()})
        for topics in enclave.iter("topics"):
            for mode in ("publish", "subscribe"):
                if topics.get(mode) == "ALLOW":
                    got[mode].update(t.text for t in topics.iter("topic"))
        for services in enclave.iter("services"):
            got["reply"].update(s.text for s in services.iter("service"))
    return out


def schedule(scenario: str = "load-step-1pct", namespace: str | None = None):
    return build_spec(scenario, *resolve(scenario, {}), namespace=namespace).schedule


def produced(sched) -> set[str]:
    return {sched.wire(t) for n in sched.nodes for t, _, _ in n.outputs}


@pytest.mark.parametrize("scenario", ["load-step-1pct", "gen-trip-pid"])
def test_each_node_may_publish_its_outputs_and_read_its_inputs_only(scenario):
    sched = schedule(scenario)
    policy = rules(security.policy_xml(sched))
    # every node of the run is a lifecycle node: its transition events besides
    common_pub = set(security.NODE_PUBLISH) | set(security.LIFECYCLE_PUBLISH)
    common_sub = set(security.NODE_SUBSCRIBE)
    for node in sched.nodes:
        got = policy[f"/vshp/{node.name}"]
        assert got["publish"] == {t for t, _, _ in node.outputs} | common_pub | {"/diagnostics"}, node.name
        assert got["subscribe"] == {t for t, _, _ in node.inputs} | common_sub, node.name
        assert "~/get_type_description" in got["reply"]  # Jazzy: node creation needs it
        assert set(security.LIFECYCLE_SERVICES) <= got["reply"]  # and a lifecycle node's services
    # the attack of the README: only the node the schedule has writing setpoints may command the plant
    writers = {e for e, g in policy.items() if base.SETPOINTS in g["publish"]}
    assert writers == {f"/vshp/{n.name}" for n in sched.nodes if base.SETPOINTS in {t for t, _, _ in n.outputs}}
    assert len(writers) == 1 and "/vshp/pll_estimator" not in writers
    assert {e for e, g in policy.items() if base.VSG_COMMAND in g["publish"]} == {"/vshp/vsg_controller"}


def test_the_recorder_reads_every_topic_of_the_run_and_publishes_none():
    sched = schedule()
    got = rules(security.policy_xml(sched))["/vshp/recorder"]
    assert produced(sched) | {"/diagnostics"} <= got["subscribe"]
    assert not (got["publish"] & (produced(sched) | {"/diagnostics"}))
    assert base.SETPOINTS in produced(sched) and base.CLOCK in produced(sched)


def test_the_operators_tools_read_every_topic_and_command_nothing():
    sched = schedule()
    got = rules(security.policy_xml(sched))["/vshp/operator"]
    assert produced(sched) <= got["subscribe"] and not (got["publish"] & produced(sched))


def test_a_namespaced_run_gets_its_own_enclaves_and_topic_names():
    policy = rules(security.policy_xml(schedule("steady-open-loop", namespace="unit2")))
    assert set(policy) == {"/unit2/plant_simulator", "/unit2/recorder", "/unit2/operator"}
    assert "/unit2/plant/measurement" in policy["/unit2/plant_simulator"]["publish"]
    assert "/vshp/plant/measurement" not in policy["/unit2/plant_simulator"]["publish"]
    assert "/clock" in policy["/unit2/plant_simulator"]["publish"]  # /clock stays global


def test_vshp_security_policy_prints_the_generated_policy():
    done = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "security", "policy", "gen-trip-pid"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    policy = rules(done.stdout)
    assert "/vshp/pid_governor" in policy and "/vshp/mpc_controller" not in policy
    assert done.stdout == security.policy_xml(schedule("gen-trip-pid"))


def test_a_domain_id_above_230_cannot_be_secured(monkeypatch, tmp_path):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "sros2" else None)
    with pytest.raises(InputError, match=r"ROS_DOMAIN_ID=231.*0-230"):
        security.check_secure(tmp_path / "ks", {"ROS_DOMAIN_ID": "231"})
    assert security.check_secure(tmp_path / "ks", {"ROS_DOMAIN_ID": "230"}) == tmp_path / "ks"


def test_a_keystore_of_another_domain_or_no_keystore_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "sros2" else None)
    ks = tmp_path / "ks"
    (ks / "enclaves").mkdir(parents=True)
    (ks / "enclaves" / "governance.xml").write_text(
        "<dds><domain_access_rules><domain_rule><domains><id>12</id></domains></domain_rule>"
        "</domain_access_rules></dds>")
    with pytest.raises(InputError, match="made for ROS_DOMAIN_ID 12, not 40"):
        security.check_secure(ks, {"ROS_DOMAIN_ID": "40"})
    assert security.check_secure(ks, {"ROS_DOMAIN_ID": "12"}) == ks
    other = tmp_path / "photos"
    other.mkdir()
    (other / "a.jpg").write_text("x")
    with pytest.raises(InputError, match="not an SROS2 keystore"):
        security.check_secure(other, {"ROS_DOMAIN_ID": "12"})


def test_the_default_keystore_is_per_domain_and_outside_the_run(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert security.default_keystore(7) == tmp_path / "vshp_ros" / "keystore-domain-7"


@pytest.mark.skipif(HAVE_SROS2, reason="checks the behaviour where sros2 is missing")
def test_secure_without_sros2_is_one_line_and_exit_2(tmp_path):
    with pytest.raises(InputError, match="--secure needs sros2"):
        security.check_secure(tmp_path / "ks", {})


@pytest.mark.parametrize("backend", ["inproc", "dds"])
def test_backends_without_dds_security_refuse_secure(backend, tmp_path):
    done = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", "steady", "--backend", backend,
                           "--secure", "--duration", "0.1", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "no DDS Security plugins" in done.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "run.partial").exists()
