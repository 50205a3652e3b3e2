"""Scripted fault campaigns: many flights of real sim-vehicle and ``quadftc fly`` processes over UDP.

- :mod:`quadftc.campaign.spec`: the campaign file (TOML), its validation and the sweep expansion;
- :mod:`quadftc.campaign.runner`: one run (a vehicle and a controller process), the results
  store and the campaign loop (skip what is done, commit each run as it ends);
- :mod:`quadftc.campaign.executors`: where runs execute (a local process pool, or Dask);
- :mod:`quadftc.campaign.report`: summary tables, the paper's tables beside ours, figures;
- :mod:`quadftc.campaign.cli`: ``quadftc campaign run`` and ``quadftc campaign report``.

The format and the outputs are described in docs/campaigns.md.
"""
