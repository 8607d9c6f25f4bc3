"""Studies: the plan of sessions, their checked arguments, where they run (processes or
Dask), resuming, studies of people, and the expectations that gate a study in CI."""
