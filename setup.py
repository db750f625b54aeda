"""Map the top-level folders into the ``escher`` namespace.

``services/`` installs as ``escher.services``, ``schemas/`` as ``escher.schemas`` and
``benchmarks/`` as ``escher.benchmarks``,
so the installed import names never squat on generic top-level names. Everything
else about the project lives in pyproject.toml.
"""

from setuptools import find_packages, setup

FOLDERS = {
    "escher": "escher",
    "escher.services": "services",
    "escher.schemas": "schemas",
    "escher.benchmarks": "benchmarks",
}


def packages_under(package: str, folder: str) -> list[str]:
    return [package] + [f"{package}.{sub}" for sub in find_packages(folder)]


setup(
    package_dir=FOLDERS,
    packages=[p for pkg, folder in FOLDERS.items() for p in packages_under(pkg, folder)],
    # (data files the code reads at run time: a non-editable install, as in the image, has
    # only what is listed here)
    package_data={"escher": ["py.typed"], "escher.services.experiment": ["*.yaml"]},
)
