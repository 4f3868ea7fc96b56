"""The launch file's lifecycle manager: drives the run's managed nodes (node.VshpNode) through
their transitions in a safe order, as nav2's lifecycle_manager does: every node configured
(parameters loaded and validated), then every node activated, the plant (the time master)
last, so no node misses tick 0.

    python -m vshp_ros.transport.rclpy_adapter.lifecycle_manager NODE... [--ros-args ...]

The nodes are named relative to this process's namespace, in the order given, the plant
last. Exit 0 once every node is active; 1, naming the node, if a transition fails or a node's
lifecycle services do not appear within SERVICE_TIMEOUT_S; 0 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import sys
import time

from .stop import StopSignal, stop_signal

STOP = stop_signal()  # before rclpy is imported: a signal while this process starts is caught too

import rclpy  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rclpy.task import Future  # noqa: E402
from rclpy.utilities import remove_ros_args  # noqa: E402

from .node import PLANT  # noqa: E402

NAME = "vshp_lifecycle_manager"
#: a node's lifecycle services must appear within this (a loaded machine imports scipy slowly)
SERVICE_TIMEOUT_S = 120.0
#: one transition (configure builds the node: the MPC's model) must end within this
TRANSITION_TIMEOUT_S = 120.0


class Stopped(Exception):
    """SIGINT/SIGTERM while waiting."""


def _wait(executor: SingleThreadedExecutor, done, timeout_s: float, stop: StopSignal) -> bool:
    end = time.monotonic() + timeout_s
    while not done() and time.monotonic() < end:
        if stop.caught is not None:
            raise Stopped
        executor.spin_once(timeout_sec=0.05)
    return done()


def transition(executor: SingleThreadedExecutor, clients: dict, names: list[str], transition_id: int,
               label: str, stop: StopSignal) -> None:
    """`transition_id` on every node of `names` at once; raises RuntimeError naming a failure."""
    futures: dict[str, Future] = {}
    for name in names:
        request = ChangeState.Request()
        request.transition.id = transition_id
        futures[name] = clients[name].call_async(request)
    _wait(executor, lambda: all(f.done() for f in futures.values()), TRANSITION_TIMEOUT_S, stop)
    for name, future in futures.items():
        if not future.done():
            raise RuntimeError(f"{name}: {label} did not end within {TRANSITION_TIMEOUT_S:.0f} s")
        if not future.result().success:
            raise RuntimeError(f"{name}: {label} failed (see its log)")


def drive(node, executor: SingleThreadedExecutor, names: list[str], stop: StopSignal) -> None:
    clients = {n: node.create_client(ChangeState, f"{n}/change_state") for n in names}
    for name, client in clients.items():
        if not _wait(executor, client.service_is_ready, SERVICE_TIMEOUT_S, stop):
            raise RuntimeError(f"{name}: no lifecycle service {client.srv_name} within {SERVICE_TIMEOUT_S:.0f} s")
    transition(executor, clients, names, Transition.TRANSITION_CONFIGURE, "configure", stop)
    others = [n for n in names if n != PLANT]
    transition(executor, clients, others, Transition.TRANSITION_ACTIVATE, "activate", stop)
    if PLANT in names:  # the time master last: everyone else already listens
        transition(executor, clients, [PLANT], Transition.TRANSITION_ACTIVATE, "activate", stop)
    node.get_logger().info(f"active: {', '.join(names)}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    stop = STOP
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NAME)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        drive(node, executor, remove_ros_args(argv)[1:], stop)
        return 0
    except Stopped:
        return 0
    except RuntimeError as err:
        print(f"{NAME}: {err}", file=sys.stderr)
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
