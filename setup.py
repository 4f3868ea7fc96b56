"""vshp_ros: an ament_python package for ROS 2 Jazzy that also installs with plain pip."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "vshp_ros"
NODES = [
    "plant_simulator",
    "pll_estimator",
    "kalman_filter",
    "mpc_controller",
    "pid_governor",
    "vsg_controller",
]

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
    install_requires=[
        "numpy>=1.24",
        "scipy>=1.10",
        "osqp>=1.0",
        "daqp>=0.5",
        "filterpy>=1.4",
        "PyYAML>=6.0",
        "matplotlib>=3.6",
        "rosbags>=0.10",
        "rich>=13",
        "cyclonedds>=0.10.5",
    ],
    extras_require={
        "test": ["pytest", "import-linter>=2.0", "ruff", "qpsolvers", "quadprog", "piqp"],
    },
    tests_require=["pytest"],
    zip_safe=True,
    entry_points={
        "console_scripts": ["vshp = vshp_ros.cli:main"]
        + [f"{name} = vshp_ros.transport.rclpy_entry:{name}" for name in NODES],
    },
)
