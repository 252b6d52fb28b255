"""Monte Carlo robustness campaigns (thin wrapper of ``aprmpc.cli.campaign``).

Example::

    python scripts/campaign.py --config campaigns/default.toml --out campaign/ --runs 50
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # small matrices: one thread per process is fastest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without relying on the editable install
    sys.path.insert(0, str(ROOT))

from aprmpc.cli.campaign import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
