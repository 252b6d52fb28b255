"""Replay run records in meshcat, or write them as a page or a figure: ``aprmpc replay``.

A thin wrapper kept so that ``python scripts/replay.py RECORD`` works in a checkout; all
options, outputs and exit codes are those of ``aprmpc replay --help``.
"""

import sys

from aprmpc.cli.replay import main

if __name__ == "__main__":
    sys.exit(main())
