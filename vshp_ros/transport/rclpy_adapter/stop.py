"""SIGINT and SIGTERM as a flag, for the rclpy processes (nodes, recorder, lifecycle manager).

`ros2 launch` sends SIGINT (then SIGTERM if a process is late); Ctrl-C sends SIGINT to every
process of the terminal's group. rclpy's own handlers are turned off (SignalHandlerOptions.NO)
and these set a flag that the spin loop reads, so no KeyboardInterrupt can land inside a
callback, destroy_node or the report: the process ends with exit 0 after writing what it
owes. Installed by the entry point before anything heavy is imported (numpy, scipy, rclpy),
so a signal while the process starts is caught too. Imports no rclpy.
"""

from __future__ import annotations

import signal
from typing import Any


class StopSignal:
    """The process's stop flag: `caught` is the first signal received, or None."""

    def __init__(self) -> None:
        self.caught: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self.caught is None:
            self.caught = signum


_STOP: StopSignal | None = None


def stop_signal() -> StopSignal:
    """The process's one StopSignal, installed on first use."""
    global _STOP
    if _STOP is None:
        _STOP = StopSignal()
    return _STOP
