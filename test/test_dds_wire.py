"""ROS 2 wire conventions of the dds transport (docs/architecture.md §5): names, type names, generated
final keyless XCDR1 types whose bytes equal rosbags' CDR, USER_DATA, QoS, ROS_DOMAIN_ID; and the
sync clock's rule of which message a node is owed. DDS work runs in a spawned child."""

from __future__ import annotations

import numpy as np
import pytest
from test_dds_support import dds_environment, in_child

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.dds import names
from vshp_ros.transport.schedule import Schedule, stamp_ns_at


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env


def sample(typename: str) -> object:
    """A message of every field kind with values that show byte order and alignment."""
    if typename == m.CLOCK:
        return m.clock(12.345)
    if typename.startswith("vshp_msgs/"):
        kw = {}
        for name, base, size in m._field_specs(typename):
            if base == "string":
                kw[name] = "ab" + name[:3]
            elif base == "bool":
                kw[name] = True
            elif size is None:
                kw[name] = 3 if base.startswith(("int", "uint")) else 0.123456789
            else:
                kw[name] = np.arange(size or 5) * 0.5 - 1.0
        return m.make(typename, 7.01, **kw)
    raise ValueError(typename)


ALL_TYPES = [*m.msg_definitions(), m.CLOCK]


# -- runs in the child ------------------------------------------------------------------------
def child_idl_bytes() -> dict:
    from vshp_ros.transport.dds import idl

    out = {}
    for typename in ALL_TYPES:
        msg = sample(typename)
        ours, theirs = idl.serialize_idl(msg), m.serialize(msg)
        cls = idl.idl_class(typename)
        out[typename] = {"header": ours[:4].hex(), "prefix_equal": ours[: len(theirs)] == theirs,
                         "tail": ours[len(theirs):].hex(), "len_mod4": len(ours) % 4,
                         "typename": cls.__idl_typename__,
                         "extensibility": cls.__idl_annotations__.get("extensibility"),
                         "keyless": bool(cls.__idl__.keyless)}
    info = m.msg_class("rmw_dds_common/msg/ParticipantEntitiesInfo")
    gid = m.msg_class("rmw_dds_common/msg/Gid")
    node = m.msg_class("rmw_dds_common/msg/NodeEntitiesInfo")
    g = gid(data=np.arange(16, dtype=np.uint8))
    pei = info(gid=g, node_entities_info_seq=[node(node_namespace="/", node_name="x", reader_gid_seq=[g],
                                                   writer_gid_seq=[g, g])])
    ours, theirs = idl.serialize_idl(pei), m.serialize(pei)
    out["discovery"] = {"header": ours[:4].hex(), "prefix_equal": ours[: len(theirs)] == theirs,
                        "typename": idl.idl_class(names.DISCOVERY_TYPE).__idl_typename__}
    return out


def child_standard_writer_roundtrip() -> dict:
    """A plain cyclonedds-python DataWriter of the generated type (as any DDS application
    would write) against the transport's raw reader: samples arrive, bytes equal rosbags'."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from vshp_ros.transport.dds import idl, qos
    from vshp_ros.transport.dds.participant import RosParticipant

    p = RosParticipant(None)
    try:
        msg = sample(m.SETPOINTS)
        r = p.reader("/vshp/test/setpoints", m.SETPOINTS)
        topic = Topic(p.dp, "rt/vshp/test/setpoints", idl.idl_class(m.SETPOINTS))
        w = DataWriter(p.dp, topic, qos.writer_qos("data"))
        got = []
        for _ in range(100):
            w.write(idl.to_idl(msg))
            p.wait(0.05)
            got += r.take_cdr()
            if got:
                break
        data = got[0][0]
        return {"arrived": len(got), "equal": data[: len(m.serialize(msg))] == m.serialize(msg),
                "domain": p.dp.get_domain_id(), "decoded": m.deserialize(data, m.SETPOINTS).source}
    finally:
        p.close()


def child_user_data_and_qos() -> dict:
    from vshp_ros.transport.dds import participant, qos

    return {
        "typehash": participant.endpoint_user_data(m.SETPOINTS).decode(),
        "hash": m.typestore().hash_rihs01(m.SETPOINTS),
        "data": repr(qos.writer_qos("data")), "clock": repr(qos.writer_qos("clock")),
        "latched": repr(qos.writer_qos("latched")), "discovery": repr(qos.writer_qos("discovery")),
        "reader_default": repr(qos.reader_qos("data")), "keep_all": repr(qos.reader_qos("data", keep_all=True)),
        "domain_unset": participant.domain_id_from_env({}),
        "domain_7": participant.domain_id_from_env({"ROS_DOMAIN_ID": "7"}),
        "domain_bad": _error(participant.domain_id_from_env, {"ROS_DOMAIN_ID": "x"}),
        "domain_range": _error(participant.domain_id_from_env, {"ROS_DOMAIN_ID": "300"}),
    }


def _error(fn, *args) -> str:
    try:
        fn(*args)
    except ValueError as err:
        return str(err)
    return ""


# -- tests ------------------------------------------------------------------------------------
def test_names():
    assert names.dds_topic("/vshp/plant/measurement") == "rt/vshp/plant/measurement"
    assert names.dds_topic("/clock") == "rt/clock"
    assert names.ros_topic("rt/vshp/setpoints") == "/vshp/setpoints"
    assert names.ros_topic("ros_discovery_info") is None
    assert names.dds_type("vshp_msgs/msg/Setpoints") == "vshp_msgs::msg::dds_::Setpoints_"
    assert names.ros_type("rosgraph_msgs::msg::dds_::Clock_") == "rosgraph_msgs/msg/Clock"
    with pytest.raises(ValueError):
        names.dds_topic("relative/topic")


def test_generated_types_are_final_keyless_xcdr1_and_equal_rosbags_bytes():
    res = in_child("test_dds_wire.child_idl_bytes")
    for typename in ALL_TYPES:
        r = res[typename]
        assert r["header"] == "00010000", typename  # XCDR1, little endian, no options
        assert r["prefix_equal"], typename
        assert set(r["tail"]) <= {"0"} and r["len_mod4"] == 0, typename  # only padding after
        assert r["typename"] == names.dds_type(typename)
        assert r["extensibility"] == "final"
        assert r["keyless"]
    assert res["discovery"]["header"] == "00010000" and res["discovery"]["prefix_equal"]
    assert res["discovery"]["typename"] == "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"


def test_a_standard_cyclonedds_writer_reaches_the_transport_reader(_env):
    res = in_child("test_dds_wire.child_standard_writer_roundtrip")
    assert res["arrived"] >= 1 and res["equal"]
    assert res["decoded"] == "absou"
    assert res["domain"] == int(_env["ROS_DOMAIN_ID"])  # ROS_DOMAIN_ID honoured


def test_user_data_qos_and_domain():
    res = in_child("test_dds_wire.child_user_data_and_qos")
    assert res["typehash"] == f"typehash={res['hash']};" and res["hash"].startswith("RIHS01_")
    assert len(res["hash"]) == len("RIHS01_") + 64
    assert "Reliable" in res["data"] and "Volatile" in res["data"] and "KeepLast(depth=10)" in res["data"]
    assert "BestEffort" in res["clock"] and "KeepLast(depth=1)" in res["clock"]
    assert "TransientLocal" in res["latched"] and "Reliable" in res["latched"]
    assert "TransientLocal" in res["discovery"] and "KeepLast(depth=1)" in res["discovery"]
    assert "Reliable" in res["reader_default"] and "KeepLast(depth=10)" in res["reader_default"]
    assert "KeepAll" in res["keep_all"]
    assert res["domain_unset"] == 0 and res["domain_7"] == 7
    assert "ROS_DOMAIN_ID" in res["domain_bad"] and "ROS_DOMAIN_ID" in res["domain_range"]


def test_owed_messages_follow_the_dataflow_order():
    scenario, cfg = resolve("load-step-1pct")
    nodes = create_nodes(cfg, scenario)
    s = Schedule.from_nodes(nodes, nodes[0].tick_s)
    assert [n.name for n in s.nodes] == ["plant_simulator", "pll_estimator", "kalman_filter",
                                         "mpc_controller", "pid_governor", "vsg_controller"]
    ns = lambda k: stamp_ns_at(k, 0.01)  # noqa: E731
    # upstream producers: their last due tick <= k
    assert s.owed_ns("pll_estimator", "/vshp/plant/measurement", 7) == ns(7)
    assert s.owed_ns("mpc_controller", "/vshp/kalman/estimate", 40) == ns(40)
    assert s.owed_ns("vsg_controller", "/vshp/setpoints", 39) == ns(38)  # the local governor, every 20 ms
    assert s.owed_ns("pid_governor", "/vshp/mpc/setpoints", 39) == ns(20)
    # feedback (producer later in the order): last due tick <= k - 1
    assert s.owed_ns("plant_simulator", "/vshp/vsg/command", 5) == ns(4)
    assert s.owed_ns("plant_simulator", "/vshp/setpoints", 20) == ns(18)
    assert s.owed_ns("plant_simulator", "/vshp/setpoints", 21) == ns(20)
    assert s.owed_ns("kalman_filter", "/vshp/setpoints", 20) == ns(18)
    assert s.owed_ns("plant_simulator", "/vshp/vsg/command", 0) is None  # nothing before tick 0
    assert s.is_upstream("plant_simulator", "/vshp/setpoints") is False
    assert s.is_upstream("vsg_controller", "/vshp/setpoints") is True
    assert Schedule.from_dict(s.to_dict()) == s
