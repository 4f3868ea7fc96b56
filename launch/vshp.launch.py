"""Start every node of a scenario on ROS 2 Jazzy (rclpy), with the installed config/ parameters.

    ros2 launch vshp_ros vshp.launch.py scenario:=load-step-1pct
    ros2 launch vshp_ros vshp.launch.py scenario:=load-step-4pct clock:=realtime record:=true
    ros2 launch vshp_ros vshp.launch.py namespace:=unit2 params_file:=my.yaml controller:=pid
    ros2 launch vshp_ros vshp.launch.py --show-args     # every argument, documented

Arguments: `ros2 launch vshp_ros vshp.launch.py --show-args` prints each, with its default
(ARGUMENTS below is their one list).

Each node gets the parameter files of share/vshp_ros/config (it reads the `/**` section and its
own `/**/NAME` one), then a file with the scenario's overrides (e.g. vsg.droop), then
params_file, then use_sim_time and the runtime.* parameters. A params_file section that
matches no node of the stack (`vsg_controller:` matches only /vsg_controller, not
/vshp/vsg_controller) stops the launch, naming it, instead of being silently dropped.
The nodes are lifecycle nodes: vshp_lifecycle_manager configures every one, then activates
them, the plant last. With clock:=realtime the nodes of dds_transport.restart.nodes
(config/transport.yaml) get launch_ros's respawn with its delay and retry limit (issue 14);
they configure and activate themselves (a respawned one has no manager to do it). The plant
publishes /clock; when it has run the last tick the launch shuts everything down (a
recording is closed cleanly) and removes its temporary folder.
"""

from __future__ import annotations

import atexit
import json
import re
import shutil
import sys
import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

# (ruff sorts `launch` as first-party because this repository has a launch/ folder)
from launch import LaunchDescription

ARGUMENTS = {
    "scenario": ("load-step-1pct", "scenario name in config/scenarios, or a scenario .yaml path"),
    "clock": ("sync", "sync: the plant is the time master (lockstep numbers); realtime: wall clock"),
    "rtf": ("1.0", "real-time factor of the realtime clock"),
    "duration": ("0", "simulated seconds; 0 = the scenario's duration"),
    "record": ("false", "true: ros2 bag record -s mcap of /NS/* (the namespace's topics), /clock and /diagnostics"),
    "bag": ("", "output folder of the recording (default vshp_bag_<scenario>)"),
    "secure": ("false", "true: SROS2 (DDS Security): one enclave per node and one for the recording, "
                        "least-privilege permissions from the nodes' ports, Enforce"),
    "keystore": ("", "with secure:=true: the SROS2 keystore, created if missing "
                     "(default: per user and ROS_DOMAIN_ID under ~/.local/share/vshp_ros/)"),
    "namespace": ("vshp", "the stack's ROS namespace: nodes /NS/NAME and topics /NS/... (as the dds backend's "
                          "--namespace NS); two stacks in two namespaces share a domain"),
    "params_file": ("", "a ROS 2 parameter file passed after the installed config/ and the scenario's overrides, "
                        "so it wins; its sections must be /**, /**/NAME or /NS/NAME (a bare NAME: matches no "
                        "namespaced node, so the launch stops)"),
    "log_level": ("info", "the nodes' ROS log level: debug, info, warn, error or fatal"),
    "use_sim_time": ("true", "true: the nodes' ROS clock follows the plant's /clock (sim time)"),
    "controller": ("", "mpc or pid: the turbine controller, in place of the scenario's `controller:` "
                       "(empty: the scenario's)"),
    "nodes": ("", "the nodes this host starts, comma-separated (e.g. plant_simulator,pll_estimator); the "
                  "others run on other hosts of the same domain (empty: every node of the run)"),
}
LOG_LEVELS = ("debug", "info", "warn", "error", "fatal")
# on a loaded machine six Python processes need more than launch's default 5 s to exit after
# SIGINT (interpreter teardown); they exit 0 on SIGTERM too, but say so only when it is late
SIGTERM_TIMEOUT_S = "20"


def _setup(context, *_args, **_kwargs):
    # vshp_ros is imported here, not at the top, so the file stays loadable for inspection
    from vshp_ros.nodes.base import normalize_namespace
    from vshp_ros.transport.rclpy_adapter import security
    from vshp_ros.transport.rclpy_adapter.node import recording_qos
    from vshp_ros.transport.rclpy_adapter.params import (
        check_params_file,
        launch_nodes,
        scenario_with,
        write_scenario_overrides,
    )

    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    scenario = arg["scenario"]
    record = _flag(arg, "record")
    secure = _flag(arg, "secure")
    config = Path(get_package_share_directory("vshp_ros")) / "config"
    files = [str(p) for p in sorted(config.glob("*.yaml"))]
    namespace = normalize_namespace(arg["namespace"])
    if arg["log_level"] not in LOG_LEVELS:
        raise ValueError(f"log_level:={arg['log_level']}: one of {', '.join(LOG_LEVELS)}")
    run_scenario = scenario_with(scenario, arg["controller"])  # a bad controller is named here
    names = launch_nodes(run_scenario, arg["nodes"])
    user = [str(Path(arg["params_file"]).resolve())] if arg["params_file"] else []
    for path in user:  # a section that matches no node would be dropped silently by rcl
        check_params_file(Path(path), [f"{namespace}/{n}" for n in names])
    scratch = Path(tempfile.mkdtemp(prefix="vshp_launch_"))
    atexit.register(shutil.rmtree, scratch, True)  # when the launch ends (the nodes read it at start)
    overrides = write_scenario_overrides(scenario, scratch / "overrides.yaml", config)
    runtime = {
        "use_sim_time": _flag(arg, "use_sim_time"),
        "runtime.scenario": scenario,
        "runtime.controller": arg["controller"],
        "runtime.clock": arg["clock"],
        "runtime.rtf": float(arg["rtf"]),
        "runtime.duration_s": float(arg["duration"]),
        "runtime.config_dir": str(config),
        # the lifecycle manager below drives the transitions (secure: the nodes themselves,
        # the SROS2 policy grants no one their lifecycle services' requests)
        "runtime.autostart": secure,
    }
    env: dict[str, str] = {}
    from vshp_ros.config import resolve
    from vshp_ros.transport.spec import build_spec

    _, cfg = resolve(scenario, {})
    schedule = build_spec(scenario, run_scenario, cfg, namespace=namespace).schedule  # as each node builds it
    if secure:  # a bad domain, keystore or a missing sros2 stops the launch here, before any process
        keystore = security.check_secure(Path(arg["keystore"]) if arg["keystore"] else None)
        security.prepare_keystore(keystore, schedule, Path(overrides).parent / "security_policy.xml")
        env = security.secure_env(keystore)

    restart = _restart(config) if arg["clock"] == "realtime" else None

    def respawn(name: str) -> dict:
        """Realtime: launch_ros respawns a node of dds_transport.restart.nodes that died
        (issue 14 item 3); sync never (a death must stay a failed run)."""
        if restart is None or not restart.enabled or name not in restart.nodes:
            return {}
        return {"respawn": True, "respawn_delay": restart.delay_s, "respawn_max_retries": restart.max_restarts}

    def enclave(name: str) -> dict:
        if not secure:
            return {}
        return {"ros_arguments": ["--enclave", security.enclave_of(name, namespace)], "additional_env": env}

    actions = []
    for name in names:
        params = dict(runtime)
        if name == "plant_simulator":
            params["runtime.expect_recorder"] = record
        if respawn(name):  # a respawned process has no manager to configure it: it starts itself
            params["runtime.autostart"] = True
        extra = {**enclave(name), **respawn(name)}
        ros_arguments = ["--log-level", arg["log_level"], *extra.pop("ros_arguments", [])]
        node = Node(package="vshp_ros", executable=name, name=name, namespace=namespace, output="screen",
                    parameters=[*files, str(overrides), *user, params],
                    ros_arguments=ros_arguments, sigterm_timeout=SIGTERM_TIMEOUT_S, **extra)
        actions.append(node)
        if name == "plant_simulator":
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node,
                on_exit=[EmitEvent(event=Shutdown(reason="plant_simulator ran its last tick"))])))
    # configure all, then activate all, the plant last (rclpy_adapter/lifecycle_manager.py)
    order = sorted((n for n in names if not respawn(n)), key=lambda n: n == "plant_simulator")
    if not secure and order:
        actions.append(ExecuteProcess(  # in the stack's namespace: it names the nodes relative to it
            cmd=[sys.executable, "-m", "vshp_ros.transport.rclpy_adapter.lifecycle_manager", *order,
                 "--ros-args", "-r", f"__ns:={namespace}"],
            name="vshp_lifecycle_manager", output="screen"))
    if record:
        out = arg["bag"] or f"vshp_bag_{Path(scenario).stem}"
        # the recorder's readers keep the nodes' history depth: a stall of the recorder up to
        # node.HISTORY_DEPTH samples loses nothing (JSON is YAML)
        qos = scratch / "record_qos.yaml"
        qos.write_text(json.dumps(recording_qos([(schedule.wire(t), typ, q) for t, typ, q in schedule.topics()])))
        actions.insert(0, ExecuteProcess(
            cmd=["ros2", "bag", "record", "-s", "mcap", "--use-sim-time", "-o", out, "--regex",
                 _record_regex(schedule), "--qos-profile-overrides-path", str(qos)],
            output="screen", sigterm_timeout=SIGTERM_TIMEOUT_S,
            # `ros2 bag record` takes no --ros-args: rcl's override variable picks its enclave
            additional_env={**env, "ROS_SECURITY_ENCLAVE_OVERRIDE": security.enclave_of(security.RECORDER, namespace)}
            if secure else None))
    return actions


def _restart(config: Path):
    """The restart policy of config/transport.yaml (the same as the dds launcher's)."""
    from vshp_ros.config import Config
    from vshp_ros.settings.transport import SECTION, DdsTransportSettings

    return Config.load(config).node(SECTION, DdsTransportSettings).restart


def _record_regex(schedule) -> str:
    """The run's topics by their exact wire names, /clock and /diagnostics: not `^/NS/.*`, which
    would take the nodes' lifecycle transition_event topics too (outside the recorder's SROS2
    permissions, they fail its topic discovery)."""
    names = sorted({schedule.wire(t) for t, _, _ in schedule.topics()} | {"/clock", "/diagnostics"})
    return "|".join(f"^{re.escape(n)}$" for n in names)


def _flag(arg: dict[str, str], name: str) -> bool:
    value = arg[name].lower()
    if value not in ("true", "false", "1", "0", "yes", "no"):
        raise ValueError(f"{name}:={arg[name]}: true or false")
    return value in ("true", "1", "yes")


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=doc)
          for name, (default, doc) in ARGUMENTS.items()),
        OpaqueFunction(function=_setup),
    ])
