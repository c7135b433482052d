"""Batch work: the task pool (in-process, local processes or Dask) and the Monte Carlo generator."""
