"""SUMO: the one module that talks to it (libsumo or TraCI), the routes it is given,
a user's configuration staged for it, and the replay of a run."""
