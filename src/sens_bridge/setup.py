from setuptools import find_packages, setup

PACKAGE = "sens_bridge"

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
    description="The bridge to a real Panda or FR3 (libfranka), and sens-fr3-sim.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "franka_bridge_node = sens_bridge.franka_bridge_node:main",
            "sens-fr3-sim = sens_bridge.fr3_sim:main",
        ],
    },
)
