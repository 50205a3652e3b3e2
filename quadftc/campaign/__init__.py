"""Scripted fault campaigns: many flights of real sim-vehicle and ``quadftc fly`` processes over UDP.

- :mod:`quadftc.campaign.spec`: loading a campaign file (TOML): the merge and validation of its runs;
- :mod:`quadftc.campaign.model`: what it loads into: RunSpec, Sweep, Campaign, CampaignError, and
  the run fields with their built-in values;
- :mod:`quadftc.campaign.sweeps`: sweep axes (field paths, values) and their combination;
- :mod:`quadftc.campaign.schedule`: a run's faults and events compiled into the fault schedule;
- :mod:`quadftc.campaign.checks`: the value checks of the file's fields;
- :mod:`quadftc.campaign.runner`: one run (a vehicle and a controller process), the results
  store and the campaign loop (skip what is done, commit each run as it ends);
- :mod:`quadftc.campaign.warm`: the warm pool: a worker's vehicle and controller processes reused
  from run to run (the vehicle rebooted, each flight forked by ``quadftc fly --serve``);
- :mod:`quadftc.campaign.scratch`: the temporary folders runs and pairs work in, removed after
  them, or after a killed worker by the next one made;
- :mod:`quadftc.campaign.executors`: where runs execute (a local process pool, or Dask);
- :mod:`quadftc.campaign.report`: summary tables, the paper's tables beside ours, figures;
- :mod:`quadftc.campaign.cli`: ``quadftc campaign run`` and ``quadftc campaign report``.

The format and the outputs are described in docs/campaigns.md.
"""
