"""Track a joint reference with one controller in closed loop: ``aprmpc track``.

A thin wrapper kept so that ``python scripts/track.py --controller aprmpc`` works in a
checkout; all options, outputs and exit codes are those of ``aprmpc track --help``.
"""

import sys

from aprmpc.cli.track import main

if __name__ == "__main__":
    sys.exit(main())
