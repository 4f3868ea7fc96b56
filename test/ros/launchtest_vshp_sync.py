"""launch_testing test of launch/vshp.launch.py with clock:=sync record:=true (20 s of the 1 %
load step): every node in the graph, the outputs by name and type, clean exits, and a bag that
`ros2 bag info` shows with every topic. Run under the ROS venv's pytest (`colcon test`) or
`launch_test test/ros/launchtest_vshp_sync.py`; see vshp_launch_checks.py.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import launch_testing
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import vshp_launch_checks as checks

BAG = Path(tempfile.mkdtemp(prefix="vshp_launchtest_sync")) / "bag"


@pytest.mark.launch_test
def generate_test_description():
    return checks.description("sync", "20.0", BAG)


class TestLoopOverTopics(checks.LoopChecks):
    pass


@launch_testing.post_shutdown_test()
class TestAfterShutdown(checks.AfterShutdownChecks):
    bag = BAG
