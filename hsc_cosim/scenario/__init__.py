"""What a session is: the schema (the ring, the open roads), reading it (YAML, `--set`, a
SUMO configuration), and the registries of conditions, controllers and scenario kinds."""
