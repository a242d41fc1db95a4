from setuptools import find_packages, setup

PACKAGE = "sens_experiments"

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
    description="Monte Carlo campaigns, reports and figures of sensplan.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sens-campaign = sens_experiments.campaign:main",
            "sens-tubes = sens_experiments.tube_check:main",
            "sens-render = sens_experiments.render:main",
            "sens-identify = sens_experiments.identify:main",
        ],
    },
)
