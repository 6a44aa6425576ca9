"""Experiments: a file of runs (a base scenario, a grid of --set values, seeds), run in
process, as fleets or on a Dask cluster, and the checker that holds each run's history to
named properties."""
