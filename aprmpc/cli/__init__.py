"""The ``aprmpc`` command: ``aprmpc track | replay | reproduce | campaign | bench ...``.

:mod:`aprmpc.cli.main` dispatches to one module per subcommand, imported only when used.
Every subcommand module provides ``build_parser() -> argparse.ArgumentParser`` and
``main(argv: list[str] | None) -> int`` (the exit code; see :mod:`aprmpc.cli.common`), so
``python -m aprmpc.cli.track`` and ``scripts/track.py`` run the same code.
"""
