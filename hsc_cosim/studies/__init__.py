"""Studies: the plan of sessions, running them (processes or Dask), resuming, and
the expectations that gate a study in CI."""
