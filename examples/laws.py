"""Target-speed laws written as plug-ins (``controller.kind: plugin``).

``VectorFollowerStopper`` is the paper's FollowerStopper (eq. 1-2) for every equipped car
at once, in NumPy: run with ``controller.rate: substep`` it gives the built-in law's
trajectories. Use it as ``controller: {kind: plugin, target:
"examples.laws:VectorFollowerStopper"}`` from the repository's root (or from any package of
yours on the Python path).
"""

from __future__ import annotations

import numpy as np

from hsc_cosim.models.plugins import Readings


class VectorFollowerStopper:
    """The FollowerStopper's ``v_cmd`` (paper eq. 1-2) of every car from its readings;
    ``dx0_m`` and ``d_mps2`` the three thresholds and decelerations (the paper's by default)."""

    def __init__(
        self,
        dx0_1_m: float = 4.5,
        dx0_2_m: float = 5.25,
        dx0_3_m: float = 6.0,
        d_1_mps2: float = 1.5,
        d_2_mps2: float = 1.0,
        d_3_mps2: float = 0.5,
    ) -> None:
        self.dx0 = (dx0_1_m, dx0_2_m, dx0_3_m)
        self.d = (d_1_mps2, d_2_mps2, d_3_mps2)

    def target_speeds(self, r: Readings) -> np.ndarray:
        gap, v, vl, u = r.gap_m, r.speed_mps, r.leader_speed_mps, r.speed_limit_mps
        dv = np.minimum(vl - v, 0.0)
        half_dv2 = 0.5 * dv * dv
        dx1, dx2, dx3 = (x + half_dv2 / d for x, d in zip(self.dx0, self.d, strict=True))
        ramp = np.minimum(np.maximum(vl, 0.0), u)
        # eq. 1 as two ramps: 0 below dx1, up to the leader's speed at dx2, up to U at dx3
        up = np.minimum(np.maximum((gap - dx1) / (dx2 - dx1), 0.0), 1.0)
        on = np.minimum(np.maximum((gap - dx2) / (dx3 - dx2), 0.0), 1.0)
        return ramp * up + (u - ramp) * on
