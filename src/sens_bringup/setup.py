from setuptools import find_packages, setup

PACKAGE = "sens_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", ["config/sensplan.yaml"]),
        (f"share/{PACKAGE}/launch", ["launch/sensplan.launch.py"]),
    ],
    zip_safe=True,
    maintainer="sensplan maintainers",
    maintainer_email="maintainers@sensplan.dev",
    description="The sensplan stack: sens-bringup, the launch file, the one parameter file.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sens-bringup = sens_bringup.bringup:main",
        ],
    },
)
