"""hsc-cosim: SUMO co-simulation of haptic shared control against phantom traffic jams."""

__version__ = "0.1.0"
