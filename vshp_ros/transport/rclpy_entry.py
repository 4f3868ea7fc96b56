"""Console entry points of the rclpy nodes: after `colcon build`,
`ros2 run vshp_ros plant_simulator --ros-args --params-file config/plant.yaml ...` calls
`plant_simulator()` here (setup.py declares one script per node of the registry, nodes/registry.NODES).
`python -m vshp_ros.transport.rclpy_entry NAME --ros-args ...` does the same (and `recorder`).

Where rclpy is missing each exits with a message that points to the DDS transport, which runs
the same node without ROS.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import sys

from ..exitcodes import EXIT_NO_ROS
from ..nodes.registry import ALL_NODES
from .rclpy_adapter.stop import stop_signal


def _no_ros(name: str) -> str | None:
    if importlib.util.find_spec("rclpy") is None:
        return (f"{name}: rclpy is not available, so this node cannot run on ROS 2 here. On a ROS 2 Jazzy "
                f"machine source /opt/ros/jazzy/setup.bash and the workspace's install/setup.bash first "
                f"(docs/ros2.md). Without ROS, run the same node over Cyclone DDS (ROS 2 wire-compatible): "
                f"vshp node {name} --backend dds --params-file FILE")
    if importlib.util.find_spec("vshp_msgs") is None:
        return (f"{name}: the vshp_msgs interfaces are not built or not sourced: colcon build --base-paths "
                f"<repo> <repo>/msg_defs, then source install/setup.bash (docs/ros2.md); without ROS: "
                f"vshp node {name} --backend dds --params-file FILE")
    return None


def run(name: str, argv: list[str] | None = None) -> int:
    """Run node `name` (or "recorder") with rclpy; the exit code."""
    problem = _no_ros(name)
    if problem:
        print(problem, file=sys.stderr)
        return EXIT_NO_ROS
    stop_signal()  # SIGINT/SIGTERM a flag from here on, before numpy, scipy and rclpy load
    if name == "recorder":
        from .rclpy_adapter.recorder import main as recorder_main

        return recorder_main(argv)
    if name not in ALL_NODES:
        print(f"unknown node '{name}'; known: {', '.join(ALL_NODES)}, recorder", file=sys.stderr)
        return 2
    from .rclpy_adapter.node import main as node_main

    return node_main(name, argv)


def exit_now(code: int) -> None:
    """Leave with `code`. After an rclpy node ran (and closed everything it wrote), at once:
    skip the interpreter's teardown, which took seconds on a loaded machine, so a `ros2
    launch` SIGINT at shutdown found the process half torn down (killed by the signal, or
    exit 255). Without rclpy (nothing ran) an ordinary sys.exit."""
    if "rclpy" not in sys.modules:
        sys.exit(code)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _entry(name: str):
    def entry() -> None:
        exit_now(run(name))

    entry.__name__ = entry.__qualname__ = name
    entry.__doc__ = f"`ros2 run vshp_ros {name}`: the {name} node on rclpy."
    return entry


# one console function per node of the registry (setup.py names them from the same table)
for _name in (*ALL_NODES, "recorder"):
    globals()[_name] = _entry(_name)
del _name


def main(argv: list[str] | None = None) -> int:
    """`python -m vshp_ros.transport.rclpy_entry NAME [--ros-args ...]`."""
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0].startswith("-"):
        print(f"usage: python -m vshp_ros.transport.rclpy_entry NAME [--ros-args ...]; NAME one of "
              f"{', '.join(ALL_NODES)}, recorder", file=sys.stderr)
        return 2
    # rclpy parses the ROS arguments from the whole argv; drop only the node name
    return run(args[0], [sys.argv[0], *args[1:]])


if __name__ == "__main__":
    exit_now(main())
