"""Compatibility module: the replay is :mod:`aprmpc.viz.replay` (split by concern into
``replay``, ``scene_log``, ``meshcat_server``, ``page`` and ``geometry``)."""

from .replay import Replay

__all__ = ["Replay"]
