"""What a session is: the scenario's schema, reading it (YAML, `--set`, a SUMO
configuration), and the kinds and conditions a scenario may have."""
