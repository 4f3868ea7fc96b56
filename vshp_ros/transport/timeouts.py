"""Timeouts of the process-based transports (dds, rclpy), in one place, each with its source.

The supervisor (`transport/supervisor.py`) reads the stop timeouts and READY_TIMEOUT_S; the
launchers of both transports (dds/launcher.py, rclpy_adapter/launcher.py) read the rest of the
second group, and pass the stop timeouts on as their `sigterm_timeout_s`/`sigkill_timeout_s`
defaults. The last group is the one value of each node-side default, for both transports:
`transport/dds/node_main.py --discovery-timeout`, the dds runner's sync timeout (a run takes
`dds_transport.sync_timeout_s` of config/transport.yaml, which holds the same value) and
`transport/rclpy_adapter/params.py` (`RuntimeSettings.discovery_timeout_s`, `timeout_s`); they
disagreed before (30 s / 10 s against 60 s / 5 s).
"""

from __future__ import annotations

# -- stopping a child (ros2/launch `ExecuteLocal`: SIGINT, then SIGTERM after `sigterm_timeout`,
#    then SIGKILL after `sigkill_timeout`; both launch configurations default to 5 s) ----------
#: polite request (STOP line or SIGINT) -> SIGTERM. ros2/launch `sigterm_timeout` default.
SIGTERM_TIMEOUT_S = 5.0
#: SIGTERM -> SIGKILL. ros2/launch `sigkill_timeout` default.
SIGKILL_TIMEOUT_S = 5.0
#: SIGKILL -> giving up on a process that still has not gone (a process in uninterruptible
#: sleep); SIGKILL cannot be caught, so this is only waited in a broken kernel state.
#: Proposed: the same as sigkill_timeout.
KILL_REAP_TIMEOUT_S = 5.0

# -- watching children ----------------------------------------------------------------------------
#: start-up until every child says VSHP_READY: Python start-up, imports and DDS discovery of
#: ~7 processes on 2 loaded cores. The dds launcher's value (launcher.py READY_TIMEOUT_S).
READY_TIMEOUT_S = 90.0
#: rclpy: after the plant's last tick, until every other process has exited by itself. The rclpy
#: launcher's value (launcher.py FINISH_GRACE_S).
FINISH_GRACE_S = 30.0
#: realtime clock: t0 is this far after GO is sent, so every node can take its first tick on time
#: (the dds launcher's value until now).
REALTIME_START_DELAY_S = 0.5
#: the recorder's longest time to drain its readers and close the bag after STOP (the dds
#: launcher's value until now).
RECORDER_CLOSE_TIMEOUT_S = 60.0
#: the run's longest wall time (`run_limit_s`): realtime: its wall duration plus this margin ...
RUN_LIMIT_REALTIME_MARGIN_S = 60.0
#: ... sync: this much plus RUN_LIMIT_SYNC_PER_SIM_S per simulated second (the dds launcher's
#: rule). Generous on purpose: a sync run takes ~0.12 s per simulated second (8.5-8.8x real
#: time); the limit only catches a run that hangs.
RUN_LIMIT_SYNC_BASE_S = 120.0
RUN_LIMIT_SYNC_PER_SIM_S = 20.0
#: how often the supervisor looks at its children (the dds launcher's 20 ms; rclpy used 50 ms).
POLL_S = 0.02

# -- the single values of the node-side defaults (both transports) --------------------------------
#: a node's wait for its peers before it starts anyway (node_main 30 s, rclpy params 60 s).
#: 60 s: discovery of ~7 processes on 2 loaded cores can take tens of seconds, and a node must
#: give up (and say so in its log) before the launcher's READY_TIMEOUT_S fails the run.
DISCOVERY_TIMEOUT_S = 60.0
#: sync clock: the longest wait for an owed input before stepping without it, counted (node_main
#: 10 s, rclpy params 5 s). 10 s: a miss breaks lockstep equality, and a dead peer is caught by
#: the launcher within POLL_S anyway, so the timeout only has to outlast scheduling stalls on a
#: loaded machine; the larger value.
SYNC_INPUT_TIMEOUT_S = 10.0


def run_limit_s(clock: str, duration_s: float, rtf: float = 1.0) -> float:
    """The longest wall time a run of `duration_s` simulated seconds may take before the launcher
    fails it ("did not end"): the same rule for the dds and the rclpy launcher."""
    if clock == "realtime":
        return duration_s / rtf + RUN_LIMIT_REALTIME_MARGIN_S
    return RUN_LIMIT_SYNC_BASE_S + RUN_LIMIT_SYNC_PER_SIM_S * duration_s
