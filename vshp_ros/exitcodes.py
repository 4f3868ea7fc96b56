"""Exit statuses of every vshp command (`vshp`, `vshp node`, the node processes).

0: done; 1: the run or node failed (a message says why; a bug keeps its traceback);
2: bad input (a flag, key or file, named in one line; nothing ran, nothing was left behind);
3: the rclpy entry point found no ROS 2; 4: the run completed, every output written, but it was
degraded (the local governor in control at the end, or an input stale past its limit;
metrics.json "degraded" and stderr say which: vshp_ros/health.py; `vshp node` for its one
node, its report's "degraded"); 130: interrupted (SIGINT or
SIGTERM). A protection trip fails the run (1).
"""

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_NO_ROS = 3
EXIT_DEGRADED = 4
EXIT_INTERRUPTED = 130
