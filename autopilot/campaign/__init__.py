"""Campaigns: Monte Carlo flights of the embedded autopilot on the nonlinear plant, on Dask.

A campaign is a TOML spec (:mod:`.spec`): a vehicle, a scenario (a fixed route or random legs),
disturbances and vehicle variations drawn from distributions, a number of runs and a master
seed.  Each run is a pure function of (spec, run index) (:mod:`.draw`, :mod:`.run`), flown
headless; its legs and the run are judged against an envelope (:mod:`.metrics`).  Runs are
executed serially, on a local Dask cluster or on any Dask scheduler (:mod:`.execute`), written
incrementally and resumable, and summarised in Parquet tables, a Markdown/CSV summary and
figures (:mod:`.report`).  ``python -m autopilot.campaign SPEC.toml --out DIR`` runs one;
``python -m autopilot.campaign replay DIR RUN`` re-flies one run (:mod:`.replay`).
``docs/campaigns.md`` is the user manual.
"""
__all__ = ["CampaignSpec", "Dist", "load_spec"]


def __getattr__(name):
    # imported on use, so that ``python -m autopilot.campaign`` can set up the process (BLAS
    # threads) before numpy is first imported
    if name in __all__:
        from autopilot.campaign import spec
        return getattr(spec, name)
    raise AttributeError(name)
