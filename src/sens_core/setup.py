from glob import glob

from setuptools import find_packages, setup

PACKAGE = "sens_core"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["description/*.urdf", "description/*.toml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/description", sorted(glob("sens_core/description/*"))),
    ],
    zip_safe=True,
    maintainer="sensplan maintainers",
    maintainer_email="maintainers@sensplan.dev",
    description="ROS-free core of sensplan: model, control law, closed loop, sensitivities.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["sens-compile = sens_core.precompile:main"]},
)
