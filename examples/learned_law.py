"""A target-speed law learned for the ring's automated ego (``controller.kind: plugin``).

The policy is a saturating function of what the sensor reads: a gap error corrected by a
headway and the closing speed, through ``tanh``, scales the speed U (at most the road's
limit), and the command rises at most as fast as a first-order lag of ``rise_s`` allows
(it falls at once). Its six numbers were learned by
``experiments/learn_ring_law.py`` (a cross-entropy method on the ring's training seeds;
``examples/learned_law.json`` holds them and how they were found; docs/learning.md): they
are the class's defaults, so ::

    controller: {kind: plugin, target: "examples.learned_law:LearnedLaw"}

runs the learned law from the repository's root, and ``controller.params`` runs another
member of the family.
"""

from __future__ import annotations

import numpy as np

from hsc_cosim.models.plugins import Readings


class LearnedLaw:
    """``v_cmd = min(U, limit) * (1 + tanh(z)) / 2`` with
    ``z = (gap - gap0_m - headway_s * v + closing_s * (v_lead - v)) / width_m``; a rise of the
    command is filtered by a lag of ``rise_s`` (memory column 0: the last command, 1: its
    time), a fall passes at once."""

    def __init__(
        self,
        u_mps: float = 4.7109,
        gap0_m: float = 4.435,
        headway_s: float = 0.3868,
        closing_s: float = 2.5893,
        width_m: float = 2.6985,
        rise_s: float = 8.4712,
    ) -> None:
        if width_m <= 0 or rise_s < 0 or u_mps <= 0:
            raise ValueError("width_m and u_mps must be positive, rise_s not negative")
        self.u_mps = u_mps
        self.gap0_m = gap0_m
        self.headway_s = headway_s
        self.closing_s = closing_s
        self.width_m = width_m
        self.rise_s = rise_s

    def target_speeds(self, r: Readings) -> np.ndarray:
        v, closing = r.speed_mps, r.leader_speed_mps - r.speed_mps
        z = (r.gap_m - self.gap0_m - self.headway_s * v + self.closing_s * closing) / self.width_m
        raw = np.minimum(self.u_mps, r.speed_limit_mps) * 0.5 * (1.0 + np.tanh(z))
        last = np.where(r.new, v, r.memory[:, 0])
        dt_s = np.where(r.new, 0.0, r.t_s - r.memory[:, 1])
        keep = self.rise_s / (self.rise_s + dt_s) if self.rise_s > 0 else 0.0
        rise = np.where(r.new, raw, keep * last + (1.0 - keep) * raw)
        cmd = np.where(raw <= last, raw, np.minimum(rise, raw))
        r.memory[:, 0] = cmd
        r.memory[:, 1] = r.t_s
        return cmd
