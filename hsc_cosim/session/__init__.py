"""A session: the engine's step loop, the ring and the open road, a script's step
listener, and what a session records and writes."""
