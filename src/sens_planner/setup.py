from setuptools import find_packages, setup

PACKAGE = "sens_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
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
        ],
    },
)
