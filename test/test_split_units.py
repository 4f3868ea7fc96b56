"""The owner's side of a run split over hosts, without DDS (transport/dds/split.py, netcfg.py):
which nodes start here, the link that stands for the others, the remote nodes' reports in the
metrics, the messages lost on the link, and the Cyclone config --interface/--peer build."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from vshp_ros.config import resolve
from vshp_ros.errors import InputError
from vshp_ros.transport.dds import netcfg
from vshp_ros.transport.dds.split import (
    RemoteNode,
    check_nodes,
    lost_on_link,
    progress_source,
    split_plan,
    with_remote_nodes,
)
from vshp_ros.transport.spec import build_spec


@pytest.fixture
def spec():
    return build_spec("load-step-1pct", *resolve("load-step-1pct"), run_id="run001")


def test_the_owner_starts_its_nodes_and_one_link_for_the_rest(spec, tmp_path):
    here, link = split_plan(spec, tmp_path / "run.json", ("plant_simulator", "recorder"), tmp_path)
    assert here == ["plant_simulator"]
    remote = link[link.index("--remote") + 1].split(",")
    assert remote == [n for n in spec.node_names if n != "plant_simulator"]
    assert split_plan(spec, tmp_path / "run.json", None, tmp_path) == (spec.node_names, None)
    assert split_plan(spec, tmp_path / "run.json", tuple(spec.node_names), tmp_path)[1] is None
    with pytest.raises(InputError, match="not a node of scenario"):
        split_plan(build_spec("gen-trip-pid", *resolve("gen-trip-pid")), Path("x"), ("mpc_controller",), tmp_path)
    with pytest.raises(InputError, match="unknown node"):
        check_nodes(("plant_simulator", "plant"))
    with pytest.raises(InputError, match="once"):
        check_nodes(("plant_simulator", "plant_simulator"))


class _Child:
    def __init__(self, name, report):
        self.name, self._r = name, report

    def report(self):
        return self._r


def test_the_link_is_replaced_by_the_remote_nodes_and_losses_beyond_the_tail_are_counted():
    plant = _Child("plant_simulator", {"sent": {"/m": 101}, "taken": {"/c": 100}})
    link = _Child("hosts", {"nodes": {"vsg_controller": {"sent": {"/c": 101}, "taken": {"/m": 95}}}})
    nodes = with_remote_nodes([plant, link])
    assert [n.name for n in nodes] == ["plant_simulator", "vsg_controller"] and isinstance(nodes[1], RemoteNode)
    assert lost_on_link(nodes) == {"/m": {"vsg_controller": 5}}  # 101 - 95 - the last tick's one
    assert progress_source([link, plant]) is plant and progress_source([link]) is link


def test_interface_and_peer_flags_are_checked_and_build_the_cyclone_config():
    env: dict[str, str] = {}
    args = argparse.Namespace(interface="lo", peer=["127.0.0.2"])
    assert netcfg.apply_network_flags(args, env)
    xml = env["CYCLONEDDS_URI"]
    assert '<NetworkInterface name="lo"/>' in xml and '<Peer address="127.0.0.1"/>' in xml
    assert '<Peer address="127.0.0.2"/>' in xml and "<AllowMulticast>false</AllowMulticast>" in xml
    assert not netcfg.apply_network_flags(argparse.Namespace(interface=None, peer=[]), env)
    with pytest.raises(InputError, match="--interface nosuchif0: no such network interface"):
        netcfg.apply_network_flags(argparse.Namespace(interface="nosuchif0", peer=[]), {})
    with pytest.raises(InputError, match=r"--peer bad\.\.name: cannot be resolved"):
        netcfg.apply_network_flags(argparse.Namespace(interface=None, peer=["bad..name"]), {})
