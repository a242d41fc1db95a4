from setuptools import find_packages, setup

PACKAGE = "sens_controller"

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
    description="1 kHz task-space torque controller node for a simulated or real Panda.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller_node = sens_controller.controller_node:main",
            "sens-execute = sens_controller.execute:main",
        ],
    },
)
