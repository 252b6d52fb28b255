"""Package layout that pyproject.toml cannot express: the top-level ``robots/`` folder is
installed as the data package ``aprmpc.robots`` (found with ``importlib.resources``).

Everything else (metadata, dependencies, console commands) is in ``pyproject.toml``.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["aprmpc", "aprmpc.*"]), "aprmpc.robots"],
    package_dir={"aprmpc.robots": "robots"},
    package_data={"aprmpc": ["py.typed"], "aprmpc.robots": ["*.urdf"]},
)
