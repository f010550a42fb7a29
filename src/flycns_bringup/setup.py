from glob import glob

from setuptools import setup

PACKAGE = "flycns_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="FlyCNS developers",
    maintainer_email="flycns@example.org",
    description="See package.xml.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "start_graph = flycns_bringup.launcher:main",
        ],
    },
)
