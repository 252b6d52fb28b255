"""Run configurations: every setting of a run as data (TOML, ``--set``, a record).

``coerce`` (values against type hints), ``options`` (what a component accepts, by
introspection), ``objects`` (callables as ``factory`` specs), ``toml_io`` (files and
``--set``), ``run_config`` (layers merged, checked, built, resolved).
"""

from .run_config import BuiltRun, Layer, RunConfig, RunSettings, build_run, compose
from .toml_io import dumps_toml, load_toml, parse_assignment

__all__ = ["BuiltRun", "Layer", "RunConfig", "RunSettings", "build_run", "compose",
           "dumps_toml", "load_toml", "parse_assignment"]
