"""Builders that write SUMO plain XML and call netconvert, and the generated default networks."""

from hsc_cosim.sumo_net.ring import RingNetwork, build_ring, read_ring

__all__ = ["RingNetwork", "build_ring", "read_ring"]
