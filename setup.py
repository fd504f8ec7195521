"""Package discovery for setuptools; every other setting is in pyproject.toml.

The folder ``baselines/`` installs as ``occbench_baselines`` (the name ``baselines`` belongs to OpenAI Baselines on
PyPI), a rename that ``[tool.setuptools.packages.find]`` cannot express, so the packages are found here: every
package under ``occbench/`` and under ``baselines/``, none listed by hand.
"""

from setuptools import find_packages, setup

BASELINES_FOLDER = "baselines"
BASELINES_PACKAGE = "occbench_baselines"

packages = find_packages(include=["occbench", "occbench.*"]) + [
    BASELINES_PACKAGE + name[len(BASELINES_FOLDER):]
    for name in find_packages(include=[BASELINES_FOLDER, f"{BASELINES_FOLDER}.*"])
]

setup(packages=packages)
