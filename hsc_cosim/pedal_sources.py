"""Where the ego's pedal positions come from.

A pedal source receives, every co-simulation sub-step, the controller's target pedal
positions and what a driver would perceive, and returns the actual accelerator and
brake positions (fractions of full travel, 0..1). The step loop only knows this
protocol, so the automation, a synthetic driver on a haptic pedal, a recorded trace or
a live device plug in without touching it.
"""

from __future__ import annotations

import math
from typing import Protocol


class PedalSource(Protocol):
    """Protocol of every pedal source.

    Attributes ``accelerator_force_n`` and ``brake_force_n`` hold the pedal forces of
    the last update where the source models them, NaN otherwise.
    """

    accelerator_force_n: float
    brake_force_n: float

    def update(
        self,
        t_s: float,
        dt_s: float,
        accelerator_target: float,
        brake_target: float,
        gap_m: float,
        speed_mps: float,
        leader_speed_mps: float,
    ) -> tuple[float, float]:
        """Return ``(accelerator, brake)`` positions after ``dt_s``."""
        ...


class AutomatedPedals:
    """Full automation: active pedals servo to the controller's targets.

    The control loader tracks the target position through a first-order lag of time
    constant ``servo_tau_s`` (exactly discretised); the driver's feet are off the pedals.
    """

    def __init__(self, servo_tau_s: float = 0.05) -> None:
        self.servo_tau_s = servo_tau_s
        self.accelerator = 0.0
        self.brake = 0.0
        self.accelerator_force_n = math.nan
        self.brake_force_n = math.nan

    def update(
        self,
        t_s: float,
        dt_s: float,
        accelerator_target: float,
        brake_target: float,
        gap_m: float,
        speed_mps: float,
        leader_speed_mps: float,
    ) -> tuple[float, float]:
        g = 1.0 if self.servo_tau_s <= 0 else 1.0 - math.exp(-dt_s / self.servo_tau_s)
        self.accelerator += g * (accelerator_target - self.accelerator)
        self.brake += g * (brake_target - self.brake)
        return self.accelerator, self.brake


class ConstantPedals:
    """Pedals held at fixed positions (tests, coast-down and full-brake experiments)."""

    def __init__(self, accelerator: float = 0.0, brake: float = 0.0) -> None:
        self.accelerator = accelerator
        self.brake = brake
        self.accelerator_force_n = math.nan
        self.brake_force_n = math.nan

    def update(self, *_: float) -> tuple[float, float]:
        """Ignore targets and perception; return the fixed positions."""
        return self.accelerator, self.brake
