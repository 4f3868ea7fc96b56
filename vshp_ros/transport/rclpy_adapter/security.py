"""SROS2 for the rclpy backend (docs/ros2.md "Security"): one enclave per process, a
least-privilege permission policy generated from the nodes' declared ports, and the checks
that make a secured run fail before anything starts.

The policy is derived, never kept by hand: a node may publish exactly its outputs and
subscribe exactly its inputs as the run's schedule has them (transport/spec.py builds it from
the ports the node classes declare), plus what every Jazzy rclpy node needs (rosout, parameter events and services,
the type-description service, /clock for use_sim_time). The recorder's enclave may subscribe
to every topic of the run and publishes nothing of the run's. Everything else is denied
(sros2 writes `<default>DENY</default>`).

This module imports neither rclpy nor sros2: `vshp security policy` runs without ROS.
Creating the keystore needs sros2 and runs in a child process (keystore.py), so the `vshp`
process never loads rclpy's DDS library.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from ...errors import InputError
from ...nodes.base import CLOCK, normalize_namespace
from ..diagnostics import TOPIC as DIAGNOSTICS_TOPIC
from ..schedule import Schedule

#: Cyclone's governance parser rejects domain ids above this (shared/ros2-jazzy README caveat)
MAX_SECURE_DOMAIN_ID = 230
#: the enclave (identity) of the recorder: vshp's rclpy recorder and `ros2 bag record`
RECORDER = "recorder"
#: rosbag2's recorder node (`ros2 bag record`), its services and event topic (rosbag2 0.26)
ROSBAG2_NODE = "rosbag2_recorder"
ROSBAG2_SERVICES = ("~/is_paused", "~/pause", "~/resume", "~/snapshot", "~/split_bagfile", "~/toggle_paused",
                    "~/record", "~/stop", "~/get_type_description")
ROSBAG2_TOPICS = ("events/write_split",)
#: the enclave of an operator's ROS 2 tools (`ros2 topic echo`, `ros2 bag info`...): it reads
#: every topic of the run and commands nothing; ros2cli names its node `_ros2cli_<pid>`, so its
#: own services are granted by a DDS wildcard (fnmatch, DDS Security 1.1 §9.4.1.3)
OPERATOR = "operator"
ROS2CLI_NODE = "_ros2cli_*"
#: what every rclpy node of Jazzy creates: its log, parameter events and services, the type
#: description service (without it node creation fails), and the sim-time clock it may follow
NODE_PUBLISH = ("/rosout", "/parameter_events")
NODE_SUBSCRIBE = ("/parameter_events", CLOCK)
NODE_SERVICES = ("~/describe_parameters", "~/get_parameter_types", "~/get_parameters", "~/list_parameters",
                 "~/set_parameters", "~/set_parameters_atomically", "~/get_type_description")
#: what a managed (lifecycle) node of the run also creates: its lifecycle services and events
LIFECYCLE_SERVICES = ("~/change_state", "~/get_state", "~/get_available_states", "~/get_available_transitions",
                      "~/get_transition_graph")
LIFECYCLE_PUBLISH = ("~/transition_event",)
SECURITY_ENV = ("ROS_SECURITY_KEYSTORE", "ROS_SECURITY_ENABLE", "ROS_SECURITY_STRATEGY")
_DOMAIN_RE = re.compile(r"<id>\s*(\d+)\s*</id>|<id_range>\s*<min>\s*(\d+)\s*</min>\s*<max>\s*(\d+)\s*</max>")


@dataclass(frozen=True)
class Grant:
    """What one enclave may do: topics it publishes and subscribes (full ROS names)."""

    enclave: str
    node: str
    publish: tuple[str, ...]
    subscribe: tuple[str, ...]
    ns: str = "/"  # the node's namespace (a vshp node's is the run's: its ~/ services live there)


def enclave_of(name: str, namespace: str | None = None) -> str:
    """The enclave of node `name` (or RECORDER, OPERATOR) of a run in `namespace`: /vshp/NAME
    by default."""
    return f"{normalize_namespace(namespace)}/{name}"


def grants(schedule: Schedule) -> list[Grant]:
    """One grant per node of the run's schedule (its declared ports, the ones the schedule is
    built from), one for the recorder and one for an operator's tools."""
    out = []
    run_topics: set[str] = set()
    for node in schedule.nodes:
        # and its /diagnostics (transport/diagnostics.py), which the recorder and operators read
        pub = tuple(sorted({schedule.wire(t) for t, _, _ in node.outputs} | {DIAGNOSTICS_TOPIC}))
        sub = tuple(sorted({schedule.wire(t) for t, _, _ in node.inputs}))
        run_topics.update(pub)
        out.append(Grant(enclave_of(node.name, schedule.namespace), node.name, pub, sub, schedule.namespace))
    everything = tuple(sorted(run_topics))
    out.append(Grant(enclave_of(RECORDER, schedule.namespace), "vshp_recorder", (), everything))
    out.append(Grant(enclave_of(OPERATOR, schedule.namespace), ROS2CLI_NODE, (), everything))
    return out


def _topics(parent: ET.Element, mode: str, names: tuple[str, ...]) -> None:
    if names:
        el = ET.SubElement(parent, "topics", {mode: "ALLOW"})
        for name in names:
            ET.SubElement(el, "topic").text = name


def _services(parent: ET.Element, names: tuple[str, ...]) -> None:
    el = ET.SubElement(parent, "services", {"reply": "ALLOW"})
    for name in names:
        ET.SubElement(el, "service").text = name


def policy_xml(schedule: Schedule) -> str:
    """The SROS2 policy (sros2 policy.xsd 0.2.0) of a run with this schedule."""
    return policy_of(grants(schedule))


def policy_of(granted: list[Grant]) -> str:
    """The SROS2 policy of these grants, each with what every rclpy node needs; the recorder's
    enclave also holds the profile of `ros2 bag record`."""
    root = ET.Element("policy", {"version": "0.2.0"})
    enclaves = ET.SubElement(root, "enclaves")
    for g in granted:
        enclave = ET.SubElement(enclaves, "enclave", {"path": g.enclave})
        profiles = ET.SubElement(enclave, "profiles")
        profile = ET.SubElement(profiles, "profile", {"ns": g.ns, "node": g.node})
        managed = g.node not in ("vshp_recorder", ROS2CLI_NODE)  # the run's nodes (node.VshpNode)
        _topics(profile, "publish", tuple(sorted({*g.publish, *NODE_PUBLISH, *(LIFECYCLE_PUBLISH if managed else ())})))
        _topics(profile, "subscribe", tuple(sorted({*g.subscribe, *NODE_SUBSCRIBE})))
        _services(profile, NODE_SERVICES + (LIFECYCLE_SERVICES if managed else ()))
        if g.node == "vshp_recorder":  # `ros2 bag record` in the same enclave
            bag = ET.SubElement(profiles, "profile", {"ns": "/", "node": ROSBAG2_NODE})
            _topics(bag, "publish", tuple(sorted({*NODE_PUBLISH, *ROSBAG2_TOPICS})))
            _topics(bag, "subscribe", tuple(sorted({*g.subscribe, *NODE_SUBSCRIBE})))
            _services(bag, ROSBAG2_SERVICES + NODE_SERVICES[:-1])
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# -- checks before anything starts ---------------------------------------------------------------
def domain_id(env: dict[str, str] | None = None) -> int:
    """ROS_DOMAIN_ID as rmw reads it (unset: 0)."""
    text = (os.environ if env is None else env).get("ROS_DOMAIN_ID", "").strip()
    return int(text) if text.isdigit() else 0


def keystore_domains(keystore: Path) -> set[int] | None:
    """The domain ids the keystore's governance allows, or None if it has no governance."""
    gov = Path(keystore) / "enclaves" / "governance.xml"
    if not gov.is_file():
        return None
    domains: set[int] = set()
    for one, lo, hi in _DOMAIN_RE.findall(gov.read_text(errors="replace")):
        domains.update({int(one)} if one else set(range(int(lo), int(hi) + 1)))
    return domains


def default_keystore(domain: int) -> Path:
    """Where `--secure` keeps its keystore when none is given: per user and per domain (a
    keystore's governance names one domain), never inside a run folder that may be shared."""
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "vshp_ros" / f"keystore-domain-{domain}"


def check_secure(keystore: Path | None, env: dict[str, str] | None = None) -> Path:
    """The keystore a secured run will use, or InputError (exit 2, one line) when sros2 is
    missing, the domain id cannot be secured or the keystore was made for another domain."""
    if importlib.util.find_spec("sros2") is None:
        raise InputError("--secure needs sros2 (ROS 2 Jazzy's `ros2 security`): source a ROS 2 install that has "
                         "it (e.g. /opt/ros/jazzy/env.sh), or run without --secure")
    domain = domain_id(env)
    if domain > MAX_SECURE_DOMAIN_ID:
        raise InputError(f"--secure: ROS_DOMAIN_ID={domain}, but DDS Security (Cyclone's governance) allows "
                         f"domain ids 0-{MAX_SECURE_DOMAIN_ID} only; choose a lower ROS_DOMAIN_ID")
    path = Path(keystore).expanduser() if keystore else default_keystore(domain)
    if path.exists() and not path.is_dir():
        raise InputError(f"--keystore {path}: not a folder")
    if path.is_dir() and any(path.iterdir()):
        domains = keystore_domains(path)
        if domains is None:
            raise InputError(f"--keystore {path}: not an SROS2 keystore (no enclaves/governance.xml); give an "
                             "empty or missing folder to create one")
        if domain not in domains:
            made = sorted(domains)[0] if len(domains) == 1 else sorted(domains)
            raise InputError(f"--keystore {path}: made for ROS_DOMAIN_ID {made}, not {domain}; use that domain, "
                             "another keystore, or a new folder")
    return path


def prepare_keystore(keystore: Path, schedule: Schedule, policy_path: Path, env: dict[str, str] | None = None) -> None:
    """Write the run's policy to `policy_path`; create the keystore if needed, an enclave per
    process if missing, and (always, so they follow the code) every enclave's permissions from
    the policy. Runs keystore.py in a child process (sros2 imports rclpy). RuntimeError with
    sros2's message if it fails."""
    policy_path.parent.mkdir(parents=True, exist_ok=True)
    policy_path.write_text(policy_xml(schedule))
    enclaves = [g.enclave for g in grants(schedule)]
    cmd = [sys.executable, "-m", "vshp_ros.transport.rclpy_adapter.keystore", str(keystore), str(policy_path),
           *enclaves]
    done = subprocess.run(cmd, env=dict(os.environ if env is None else env), capture_output=True, text=True,
                          timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"creating the SROS2 keystore {keystore} failed: "
                           f"{(done.stderr or done.stdout).strip().splitlines()[-1:]}")


def secure_env(keystore: Path) -> dict[str, str]:
    """The environment that makes rcl load the enclave and enforce it (rcl's variables)."""
    return {"ROS_SECURITY_KEYSTORE": str(Path(keystore).resolve()), "ROS_SECURITY_ENABLE": "true",
            "ROS_SECURITY_STRATEGY": "Enforce"}
