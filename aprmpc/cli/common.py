"""What every ``aprmpc`` subcommand shares: parsers, verbosity, errors and exit codes.

Exit codes (all subcommands):

* ``0`` — done;
* ``1`` — the work failed: a run that did not complete, a server that died, an output
  that could not be written;
* ``2`` — usage: an unknown or malformed option, a value out of range, a configuration
  key that does not exist, an input file (configuration, record, URDF) that cannot be used;
* ``130`` / ``143`` — interrupted by Ctrl-C / SIGTERM (a run record is finalised first).

Errors are one line on stderr, ``aprmpc <command>: error: <what>``, without a traceback
(``-v`` adds the traceback of an unexpected error).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import textwrap
from collections.abc import Callable

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_TERMINATED", "EXIT_USAGE",
           "Failure", "UsageError", "make_parser", "run_main", "say", "verbosity"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143

#: verbosity set by ``aprmpc -q/-v`` before the subcommand (-1 quiet, 0 normal, 1+ verbose)
DEFAULT_VERBOSITY = [0]


class UsageError(Exception):
    """Bad input from the user: exit code 2, the message on one line."""


class Failure(Exception):
    """The work failed: exit code 1, the message on one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        raise UsageError(f"{message} (see {self.prog} --help)")


def make_parser(prog: str, summary: str, details: str = "", examples: str = ""
                ) -> argparse.ArgumentParser:
    """A parser with ``-q/-v``, plain-text ``--help`` (summary, details, examples)."""
    description = summary.strip()
    if details:
        description += "\n\n" + textwrap.dedent(details).strip()
    epilog = ("examples:\n" + textwrap.indent(textwrap.dedent(examples).strip(), "  ")
              if examples else None)
    p = _Parser(prog=prog, description=description, epilog=epilog,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="count", default=0,
                   help="print only errors (and the outputs asked for)")
    g.add_argument("-v", "--verbose", action="count", default=0,
                   help="print progress; -vv also debug messages and tracebacks")
    return p


def verbosity(args: argparse.Namespace) -> int:
    """-1 quiet, 0 normal, 1 verbose, 2 debug (``aprmpc -q/-v`` is the default)."""
    level = DEFAULT_VERBOSITY[0] + getattr(args, "verbose", 0) - getattr(args, "quiet", 0)
    return max(-1, min(2, level))


class _CurrentStderr(logging.StreamHandler):
    """A stream handler that writes to whatever ``sys.stderr`` is when it emits (a command
    run twice in one process, under ``contextlib.redirect_stderr``, must not write to the
    first call's closed stream)."""

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def configure_logging(level: int) -> None:
    """Log aprmpc's messages to stderr at the level of the verbosity."""
    logger = logging.getLogger("aprmpc")
    if level >= 1:
        logger.setLevel(logging.INFO if level == 1 else logging.DEBUG)
    handler = next((h for h in logger.handlers if getattr(h, "_aprmpc_cli", False)), None)
    if handler is None:
        handler = _CurrentStderr()
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        handler._aprmpc_cli = True  # type: ignore[attr-defined]
        logger.addHandler(handler)
    handler.setLevel({-1: logging.ERROR, 0: logging.WARNING, 1: logging.INFO}.get(
        level, logging.DEBUG))
    # the commands report a run's status themselves: the runner's log only when verbose
    handler.filters.clear()
    if level < 1:
        handler.addFilter(lambda record: record.name != "aprmpc.sim.runner")


def say(args: argparse.Namespace, *lines: str) -> None:
    """Print to stdout unless quiet."""
    if verbosity(args) >= 0:
        for line in lines:
            print(line, flush=True)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def run_main(prog: str, parser: argparse.ArgumentParser, argv: list[str] | None,
             body: Callable[[argparse.Namespace], int]) -> int:
    """Parse ``argv`` and run ``body(args)``, mapping errors to one line and an exit code.

    :class:`UsageError` and aprmpc's input errors (ConfigError, RecordError, unknown
    robot, bad URDF) give 2; :class:`Failure`, ``OSError`` and ``RuntimeError`` give 1;
    Ctrl-C gives 130, SIGTERM 143.
    """
    from ..exceptions import ConfigError, RecordError, RobotFileError, RobotNotFound

    terminated = []

    def on_term(signum, frame):
        terminated.append(signum)
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread: leave SIGTERM alone
        previous = None
    args = None
    try:
        args = parser.parse_args(argv)
        configure_logging(verbosity(args))
        return body(args)
    except SystemExit as exc:  # --help / --version
        return exc.code if isinstance(exc.code, int) else EXIT_OK
    except (UsageError, ConfigError, RecordError, RobotNotFound, RobotFileError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (Failure, OSError, RuntimeError, ValueError) as exc:
        if args is not None and verbosity(args) >= 2:
            import traceback

            traceback.print_exc()
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt as exc:
        print(f"{prog}: {_one_line(exc) if exc.args else 'interrupted'}", file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
