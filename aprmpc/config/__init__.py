r"""Run configurations: a closed-loop run described as data — layers merged, checked,
built, and written back.

A **run configuration** is a table (TOML file, ``--set`` overrides, a record's
``meta["config"]``)::

    duration = 10.0          # [s]            Ts = 0.01 [s], seed, start, x0, t0,
    [robot]                  # record_predictions: the fields of RunSettings
    name = "three_link"      # a known robot or a URDF path; the other keys: load_robot's
    [controller]
    name = "aprmpc"          # a name of aprmpc.CONTROLLERS; the other keys: its options
    Np = 10                  #   (constructor keywords, MPCSettings fields, ...)
    [scenario]
    name = "disturbed"       # a name of aprmpc.SCENARIOS; the other keys: make_scenario's
    [plant]                  # PlantConfig fields, overriding the scenario's plant
    [reference]
    name = "default"         # aprmpc.default_reference(robot, ...), or factory = "mod:Name"

``robot = "ur5"`` is short for ``[robot] name = "ur5"`` (likewise controller, scenario).
Every option comes from introspection (:mod:`aprmpc.config.options`), so new fields of
the controllers' or plant's settings appear here without any change.

Layers are merged in order (defaults, ``--from-record``, ``--config``, flags, ``--set``);
:mod:`aprmpc.config.layers` says what a layer that changes a component discards.

:func:`build_run` makes the robot, reference, controller, scenario and plant, checking
everything with errors that name the key (:class:`~aprmpc.exceptions.ConfigError`), and
returns them with the **resolved** configuration: every option at its effective value,
the plant's full configuration, the reference as an object spec and the start state, so
that building the resolved configuration again gives the same run.

Modules: ``run_settings`` (the top level), ``layers`` (merging, provenance), ``options``
(what a component accepts, by introspection), ``coerce`` (values against type hints),
``objects`` (callables as ``factory`` specs), ``attribution`` (which key an error is
about), ``build`` (the objects and the resolved configuration), ``toml_io`` (files and
``--set``).
"""

from .build import BuiltRun, build_run
from .layers import Layer, RunConfig, compose, set_dotted
from .run_settings import RunSettings
from .toml_io import dumps_toml, load_toml, parse_assignment

__all__ = ["BuiltRun", "Layer", "RunConfig", "RunSettings", "build_run", "compose",
           "dumps_toml", "load_toml", "parse_assignment", "set_dotted"]
