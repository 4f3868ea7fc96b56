"""Start every node of a scenario on ROS 2 Jazzy (rclpy), with the installed config/ parameters.

    ros2 launch vshp_ros vshp.launch.py scenario:=load-step-1pct
    ros2 launch vshp_ros vshp.launch.py scenario:=load-step-4pct clock:=realtime record:=true

Arguments:
  scenario  name in config/scenarios (or a scenario .yaml path)     default load-step-1pct
  clock     sync (plant is time master, lockstep numbers) | realtime  default sync
  rtf       real-time factor of the realtime clock                    default 1.0
  duration  simulated seconds; 0 = the scenario's                     default 0
  record    true: also `ros2 bag record -s mcap` of /vshp/*, /clock, /diagnostics  default false
  bag       output folder of the recording                             default vshp_bag_<scenario>
  secure    true: SROS2, every node (and the recording) in its own enclave, Enforce  default false
  keystore  with secure: the keystore, created if missing   default ~/.local/share/vshp_ros/keystore-domain-<id>

Each node gets the parameter files of share/vshp_ros/config (it reads the `/**` section and its
own), then a file with the scenario's overrides (e.g. vsg.droop), then use_sim_time and the
runtime.* parameters. The plant publishes /clock; when it has run the last tick the launch
shuts everything down (a recording is closed cleanly).
"""

from __future__ import annotations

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
    "record": ("false", "true: ros2 bag record -s mcap of /vshp/*, /clock and /diagnostics"),
    "bag": ("", "output folder of the recording (default vshp_bag_<scenario>)"),
    "secure": ("false", "true: SROS2 (DDS Security): one enclave per node and one for the recording, "
                        "least-privilege permissions from the nodes' ports, Enforce"),
    "keystore": ("", "with secure:=true: the SROS2 keystore, created if missing "
                     "(default: per user and ROS_DOMAIN_ID under ~/.local/share/vshp_ros/)"),
}
RECORD_REGEX = r"^/vshp/.*|^/clock$|^/diagnostics$"
# on a loaded machine six Python processes need more than launch's default 5 s to exit after
# SIGINT (interpreter teardown); they exit 0 on SIGTERM too, but say so only when it is late
SIGTERM_TIMEOUT_S = "20"


def _setup(context, *_args, **_kwargs):
    # vshp_ros is imported here, not at the top, so the file stays loadable for inspection
    from vshp_ros.config import load_scenario
    from vshp_ros.nodes.registry import node_names
    from vshp_ros.transport.rclpy_adapter import security
    from vshp_ros.transport.rclpy_adapter.params import write_scenario_overrides

    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    scenario = arg["scenario"]
    record = arg["record"].lower() in ("true", "1", "yes")
    config = Path(get_package_share_directory("vshp_ros")) / "config"
    files = [str(p) for p in sorted(config.glob("*.yaml"))]
    overrides = write_scenario_overrides(scenario, Path(tempfile.mkdtemp(prefix="vshp_launch_")) / "overrides.yaml",
                                         config)
    runtime = {
        "use_sim_time": True,
        "runtime.scenario": scenario,
        "runtime.clock": arg["clock"],
        "runtime.rtf": float(arg["rtf"]),
        "runtime.duration_s": float(arg["duration"]),
        "runtime.config_dir": str(config),
    }
    names = node_names(load_scenario(scenario))
    secure = arg["secure"].lower() in ("true", "1", "yes")
    env: dict[str, str] = {}
    if secure:  # a bad domain, keystore or a missing sros2 stops the launch here, before any process
        keystore = security.check_secure(Path(arg["keystore"]) if arg["keystore"] else None)
        from vshp_ros.config import resolve
        from vshp_ros.transport.spec import build_spec

        schedule = build_spec(scenario, *resolve(scenario, {})).schedule  # as each node builds it
        security.prepare_keystore(keystore, schedule, Path(overrides).parent / "security_policy.xml")
        env = security.secure_env(keystore)

    def enclave(name: str) -> dict:
        if not secure:
            return {}
        return {"ros_arguments": ["--enclave", security.enclave_of(name)], "additional_env": env}

    actions = []
    for name in names:
        params = dict(runtime)
        if name == "plant_simulator":
            params["runtime.expect_recorder"] = record
        node = Node(package="vshp_ros", executable=name, name=name, output="screen",
                    parameters=[*files, str(overrides), params], sigterm_timeout=SIGTERM_TIMEOUT_S,
                    **enclave(name))
        actions.append(node)
        if name == "plant_simulator":
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node,
                on_exit=[EmitEvent(event=Shutdown(reason="plant_simulator ran its last tick"))])))
    if record:
        out = arg["bag"] or f"vshp_bag_{Path(scenario).stem}"
        actions.insert(0, ExecuteProcess(
            cmd=["ros2", "bag", "record", "-s", "mcap", "--use-sim-time", "-o", out, "--regex", RECORD_REGEX],
            output="screen", sigterm_timeout=SIGTERM_TIMEOUT_S,
            # `ros2 bag record` takes no --ros-args: rcl's override variable picks its enclave
            additional_env={**env, "ROS_SECURITY_ENCLAVE_OVERRIDE": security.enclave_of(security.RECORDER)}
            if secure else None))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=doc)
          for name, (default, doc) in ARGUMENTS.items()),
        OpaqueFunction(function=_setup),
    ])
