"""Pin the BLAS thread count from ``--blas-threads N`` before numpy is imported.

Import this first in a benchmark script. Multi-threaded BLAS on small matrices made the
p99 step time 3-5x worse on the 2-core development VM, so the default is 1; ``0`` keeps
the library's own default.
"""

from __future__ import annotations

import os
import sys


def blas_threads(argv: list[str]) -> str:
    """The value of ``--blas-threads`` in ``argv`` (``"1"`` when absent)."""
    for i, arg in enumerate(argv):
        if arg == "--blas-threads" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--blas-threads="):
            return arg.split("=", 1)[1]
    return "1"


THREADS = blas_threads(sys.argv[1:])
if THREADS != "0":
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = THREADS
