"""Package layout only; the metadata is in pyproject.toml.

The sweep files live in the top-level ``sweeps/`` folder of the repository and
are installed as the data package ``rtobjax._sweeps`` (``package_dir`` maps it
onto ``sweeps/``), for ``pip install .``, wheels and ``pip install -e .`` alike.
pyproject.toml cannot add a mapped package to ``packages.find``, hence this file."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["rtobjax", "rtobjax.*"]), "rtobjax._sweeps"],
    package_dir={"rtobjax._sweeps": "sweeps"},
    package_data={"rtobjax._sweeps": ["*.toml"]},
)
