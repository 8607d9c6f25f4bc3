"""The environments' reward: named terms of the paper's metrics, each with its weight.

The paper judges a session by its speed spread (the platoon's and the ego's speed
standard deviation), its braking (brake presses), the gaps kept and collisions (section
IV; :mod:`hsc_cosim.metrics.registry`). A reward per step cannot be those session
statistics, so each term is an instantaneous stand-in with the same sense; the reward of
a step is minus the weighted sum of the terms integrated over its SUMO steps (``dt``
times each step's value), minus ``collision`` once at a contact. The integral makes an
episode's return the same whatever the decision interval.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class RewardWeights:
    """The weight of each reward term (constructor keywords ``w_<term>``).

    ``speed_spread`` [1/(m/s) per s]: the ring's cars' speed standard deviation at the
    step (on an open road: the car's speed difference to its leader), the stand-in of
    the platoon and ego speed std. ``braking`` [per s]: the ego's brake pedal position
    (0-1), the stand-in of brake presses. ``gap`` [1/m per s]: how far the gap is below
    ``gap_floor_m``. ``standing`` [per s]: the share of the ring's cars slower than
    ``metrics.standstill_speed_mps`` (the paper's jam: a car stands; on an open road
    whether the car stands), which keeps "everyone stops" (no spread) from paying.
    ``collision``: once, at the ego's first contact (gap at most zero), which ends
    the episode.
    """

    speed_spread: float = 1.0
    braking: float = 0.5
    gap: float = 0.5
    standing: float = 1.0
    collision: float = 100.0
    gap_floor_m: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise TypeError(f"w_{f.name}: a number, not {type(value).__name__}")
            if not math.isfinite(value) or value < 0:
                name = f.name if f.name == "gap_floor_m" else f"w_{f.name}"
                raise ValueError(f"{name}: a finite number at least 0, not {value!r}")

    def as_dict(self) -> dict[str, float]:
        return asdict(self)
