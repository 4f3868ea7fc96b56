"""vshp_ros: an ament_python package for ROS 2 Jazzy that also installs with plain pip."""

import ast
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "vshp_ros"


def registry_nodes() -> list[str]:
    """The node names of the one node registry (vshp_ros/nodes/registry.py, `NODES`), read by
    parsing the file: setup.py must not import the package's dependencies."""
    tree = ast.parse((Path(__file__).resolve().parent / PACKAGE / "nodes" / "registry.py").read_text())
    for node in tree.body:
        target = node.target if isinstance(node, ast.AnnAssign) else (node.targets[0] if isinstance(node, ast.Assign)
                                                                       else None)
        if getattr(target, "id", None) == "NODES":
            return list(ast.literal_eval(node.value))
    raise RuntimeError("vshp_ros/nodes/registry.py defines no NODES table")


NODES = registry_nodes()

REQUIRES = [
    "numpy>=1.24",
    "scipy>=1.10",
    "osqp>=1.0",
    "daqp>=0.5",
    "filterpy>=1.4",
    "PyYAML>=6.0",
    "matplotlib>=3.6",
    "rosbags>=0.10",
    "rich>=13",
    "cyclonedds>=0.10.5,<12",  # private APIs used: transport/dds/participant.py
]

CLUSTER = ["dask[distributed]>=2024.1", "threadpoolctl>=3"]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Variable speed hydropower control stack (MPC + VSG) for fast frequency reserves",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/studies", glob("config/studies/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/msg", glob("msg_defs/msg/*.msg")),
    ],
    install_requires=REQUIRES,
    extras_require={
        # `vshp study ... --scheduler ADDRESS`: the designs on a Dask distributed cluster (here and on
        # its workers); threadpoolctl pins the workers' BLAS to one thread
        "cluster": CLUSTER,
        # the cluster extra too: test_studies.py runs a study on a two-worker LocalCluster
        # pytest-rerunfailures: the few realtime tests marked flaky, each with its reason
        "test": ["pytest", "pytest-rerunfailures", "import-linter>=2.0", "ruff", "qpsolvers", "quadprog", "piqp",
                 *CLUSTER],
    },
    tests_require=["pytest"],
    zip_safe=True,
    entry_points={
        # `vshp` also lands in lib/vshp_ros in a colcon workspace: `ros2 run vshp_ros vshp ...`
        "console_scripts": ["vshp = vshp_ros.cli:main"]
        + [f"{name} = vshp_ros.transport.rclpy_entry:{name}" for name in NODES],
    },
)
