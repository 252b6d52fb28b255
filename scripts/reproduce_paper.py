"""Reproduce the paper's experiments (Tables 2-3, Figures 4-10): ``aprmpc reproduce``.

A thin wrapper kept so that ``python scripts/reproduce_paper.py`` works in a checkout;
all options, outputs and exit codes are those of ``aprmpc reproduce --help``. The library
logic lives in ``aprmpc/paper/`` (experiments, execution, tables, verdicts, render,
figures, outputs).
"""

import os
import sys

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # small matrices: one thread per process is fastest

from aprmpc.cli.reproduce import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(command="python scripts/reproduce_paper.py"))
