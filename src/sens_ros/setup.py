from setuptools import Extension, find_packages, setup

PACKAGE = "sens_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The outbox's sender thread, in C so that it never takes the GIL (sens_ros/outbox.py).
    ext_modules=[Extension(f"{PACKAGE}._sender", [f"{PACKAGE}/_sender.c"])],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    zip_safe=True,
    maintainer="sensplan maintainers",
    maintainer_email="maintainers@sensplan.dev",
    description="ROS 2 glue of sensplan: messages, QoS, spin loop, recording, sens-replay.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sens-replay = sens_ros.replay:main",
        ],
    },
)
