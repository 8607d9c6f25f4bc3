"""SUMO: the one module that talks to it (libsumo or TraCI), its command lines, the way
ahead of a car, the routes it is given, a configuration staged for it, a run's replay."""
