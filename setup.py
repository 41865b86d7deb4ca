"""ament_python-compatible setup: `pip install -e .` here, or `colcon build` in a ROS 2 workspace."""

from setuptools import find_packages, setup

PACKAGE = "nwm"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Navigation world model served as a ROS 2 Jazzy node",
    license="Apache-2.0",
    python_requires=">=3.11",
    packages=find_packages(include=["nwm_core", "nwm_core.*", "nwm_ros", "nwm_ros.*"]),
    package_data={"nwm_core": ["weights/*.safetensors", "weights/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # example parameters (--params-file), one file a node
        (f"share/{PACKAGE}/config", [f"config/{name}.yaml" for name in ("nwm_node", "nwm_sim", "nwm_follower")]),
    ],
    install_requires=[],  # pinned in requirements.txt; ROS packages come from the workspace
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "nwm = nwm_ros.cli:main",
            "nwm_node = nwm_ros.node:main",
            "nwm_sim = nwm_ros.sim:main",
            "nwm_follower = nwm_ros.follower:main",
            "nwm_route_recorder = nwm_ros.route_recorder:main",
        ],
    },
)
