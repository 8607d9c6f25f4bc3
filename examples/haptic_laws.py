"""Haptic feedback laws written as plug-ins (``haptic.kind: plugin``).

``PaperStiffness`` is the paper's stiffness feedback (eq. 4) for every haptic car at once,
in NumPy: run with ``haptic.rate: substep`` it gives the built-in law's trajectories; its
gains as params give another schedule (``haptic.params.kh_release_n_per_rad2``).
``ForceFeedback`` keeps the passive stiffness and adds a force that pushes the foot back
when the pedal is pressed beyond the automation's target, the other way a haptic gas
pedal supports car following (Mulder, Abbink, van Paassen and Mulder, IEEE Transactions
on Intelligent Transportation Systems, 2011). Use them as ``haptic: {kind: plugin,
target: "examples.haptic_laws:ForceFeedback"}`` from the repository's root (or from any
package of yours on the Python path).
"""

from __future__ import annotations

import numpy as np

from hsc_cosim.models.haptic_laws import Feedback, PedalReadings


class PaperStiffness:
    """``K_hc = max(K + K_h (S_p - S_target), K_min)`` (paper eq. 4), ``K_h`` the release
    gain above the target and the press gain below it (N/rad²); the target is the pedal
    controller's, no force is added."""

    def __init__(
        self,
        kh_release_n_per_rad2: float = 300.0,
        kh_press_n_per_rad2: float = 30.0,
        min_stiffness_n_per_rad: float = 1.0,
    ) -> None:
        self.kh_release = kh_release_n_per_rad2
        self.kh_press = kh_press_n_per_rad2
        self.k_min = min_stiffness_n_per_rad

    def feedback(self, r: PedalReadings) -> Feedback:
        error = r.angle_rad - r.target_rad
        kh = np.where(error > 0.0, self.kh_release, self.kh_press)
        return Feedback(r.target_rad, np.maximum(r.stiffness_n_per_rad + kh * error, self.k_min))


class ForceFeedback:
    """The passive stiffness ``K`` and an added force ``gain (S_p - S_target)`` while the
    pedal is beyond its target (N per rad of excess, at most ``max_force_n``): the
    foot is pushed back towards the target, nothing pulls it down."""

    def __init__(self, gain_n_per_rad: float = 60.0, max_force_n: float = 10.0) -> None:
        self.gain, self.max_force_n = gain_n_per_rad, max_force_n

    def feedback(self, r: PedalReadings) -> Feedback:
        excess = np.maximum(r.angle_rad - r.target_rad, 0.0)
        force = np.minimum(self.gain * excess, self.max_force_n)
        return Feedback(r.target_rad, np.full(r.car.size, r.stiffness_n_per_rad), force)
