"""ament_python package: `colcon build` installs the executables under lib/fts_control (ros2 run)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "fts_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml", "README.md"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/profiles", glob("config/profiles/*.yaml")),
        (f"share/{PACKAGE}/config/toolpaths", glob("config/toolpaths/*.csv")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.csv") + glob("config/*.xml")),
    ],
    install_requires=["setuptools", "numpy", "pyyaml"],
    zip_safe=True,
    maintainer="fts_control maintainers",
    maintainer_email="fts-control@example.com",
    description="ILC-ASMC precision control of a piezo fast tool servo, with a simulated plant and ROS 2 nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller = fts_control.ros.controller_node:main",
            "simulator = fts_control.ros.simulator_node:main",
            "supervisor = fts_control.ros.supervisor_node:main",
            "cell = fts_control.ros.cell:main",
            "experiment = fts_control.tools.experiment:main",
            "identify = fts_control.identify:main",
            "report = fts_control.tools.report:main",
            "fault_report = fts_control.campaign.report:main",
        ],
    },
)
