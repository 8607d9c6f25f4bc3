"""Metrics from a run's files (no SUMO): the ring's (the paper's section IV), an open
road's and a configuration's network, and the trajectory geometry they share."""
