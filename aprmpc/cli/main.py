"""``aprmpc``: the command-line entry point, dispatching to the subcommand modules."""

from __future__ import annotations

import importlib
import sys

from .. import __version__
from .common import DEFAULT_VERBOSITY, EXIT_OK, EXIT_USAGE

__all__ = ["COMMANDS", "main"]

#: subcommand -> (module, one-line summary); each module has build_parser() and main(argv)
COMMANDS = {
    "track": ("aprmpc.cli.track", "run one controller in closed loop and report its metrics"),
    "replay": ("aprmpc.cli.replay", "replay run records in the browser, or as a page or figure"),
    "reproduce": ("aprmpc.cli.reproduce", "reproduce the paper's experiments (Tables 2-3, "
                                          "Figures 4-10)"),
    "campaign": ("aprmpc.cli.campaign", "run a Monte Carlo campaign of closed-loop runs"),
    "bench": ("aprmpc.cli.bench", "time the control step of each controller on this machine"),
}

USAGE = "usage: aprmpc [--version] [-q | -v] <command> [options]"


def _help() -> str:
    width = max(len(c) for c in COMMANDS)
    lines = [USAGE, "", "Robust adaptive model predictive control of robot arms.", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items()]
    lines += ["", "options:",
              "  --version      print the version and exit",
              "  -q, --quiet    print only errors (before the command: for every command)",
              "  -v, --verbose  print progress; -vv debug messages and tracebacks",
              "  -h, --help     print this help",
              "", "'aprmpc <command> --help' describes a command. Exit codes: 0 done, "
              "1 the work failed,", "2 usage error, 130 interrupted (Ctrl-C)."]
    return "\n".join(lines)


def _usage_error(msg: str) -> int:
    print(f"aprmpc: error: {msg} (see aprmpc --help)", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    """Run ``aprmpc`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    level = 0
    while argv and argv[0].startswith("-"):
        opt = argv.pop(0)
        if opt == "--version":
            print(f"aprmpc {__version__}")
            return EXIT_OK
        if opt in ("-h", "--help"):
            print(_help())
            return EXIT_OK
        if opt in ("-q", "--quiet"):
            level -= 1
        elif opt in ("-v", "--verbose"):
            level += 1
        elif opt.startswith("-") and set(opt[1:]) <= {"q", "v"} and not opt.startswith("--"):
            level += opt.count("v") - opt.count("q")
        else:
            return _usage_error(f"unknown option {opt!r} before the command")
    if not argv:
        print(_help(), file=sys.stderr)
        return EXIT_USAGE
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        return _usage_error(f"unknown command {name!r}: the commands are "
                            f"{', '.join(COMMANDS)}")
    module_name = COMMANDS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        return _usage_error(f"the command {name!r} is not available in this version of "
                            f"aprmpc ({__version__}): its module {module_name} is not installed")
    DEFAULT_VERBOSITY[0] = level
    if level:
        from .common import configure_logging

        configure_logging(max(-1, min(2, level)))
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
