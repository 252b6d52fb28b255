"""Monte Carlo robustness campaigns on dask.distributed.

A campaign file (TOML, :mod:`aprmpc.campaign.spec`) names arms, controllers and a
distribution for every scenario dimension; :mod:`~aprmpc.campaign.sampler` draws each run's
plant, reference and faults from seeds derived from the campaign seed;
:mod:`~aprmpc.campaign.worker` runs one closed loop into one row;
:mod:`~aprmpc.campaign.engine` maps runs over a dask cluster into a Parquet dataset
(:mod:`~aprmpc.campaign.dataset`), resuming what is finished;
:mod:`~aprmpc.campaign.scoreboard` summarises the dataset.
"""

from .campaign import plan_runs, rerun, run_campaign
from .engine import map_runs
from .spec import CampaignSpec, load_campaign

__all__ = ["CampaignSpec", "load_campaign", "map_runs", "plan_runs", "rerun", "run_campaign"]
