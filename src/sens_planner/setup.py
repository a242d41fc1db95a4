from glob import glob

from setuptools import find_packages, setup

PACKAGE = "sens_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["description/*.urdf", "description/*.toml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/description", sorted(glob("sens_planner/description/*"))),
        (f"share/{PACKAGE}/config", ["config/sensplan.yaml"]),
        (f"share/{PACKAGE}/launch", ["launch/sensplan.launch.py"]),
    ],
    zip_safe=True,
    maintainer="sensplan maintainers",
    maintainer_email="maintainers@sensplan.dev",
    description="Sensitivity-aware trajectory planning for a Panda with an uncertain payload.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sens-plan = sens_planner.cli:main",
            "planner_node = sens_planner.planner_node:main",
            "sens-bringup = sens_planner.bringup:main",
            "sens-replay = sens_planner.replay:main",
        ],
    },
)
