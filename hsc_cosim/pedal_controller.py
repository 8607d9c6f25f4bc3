"""Accelerate / coast / brake selection with two PIDs (paper eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hsc_cosim.config import ControllerConfig
from hsc_cosim.pid import Pid

ACCELERATE, COAST, BRAKE = 1, 0, -1


def pedal_mode(speed_error_mps: float, coast_band_mps: float = 0.25) -> int:
    """Mode of paper eq. 3 from ``v_cmd - v``.

    Returns ``ACCELERATE`` (1) if the error is above 0, ``COAST`` (0) in
    ``[-coast_band, 0]``, ``BRAKE`` (-1) below ``-coast_band``.
    """
    if speed_error_mps > 0.0:
        return ACCELERATE
    if speed_error_mps >= -coast_band_mps:
        return COAST
    return BRAKE


@dataclass(slots=True)
class PedalController:
    """Target pedal positions from the speed error (paper eq. 3).

    The accelerator PID acts on ``v_cmd - v``; the brake PID on ``v - v_cmd``
    (the overspeed, positive while braking), gains as printed in the paper,
    including the brake PID's negative ``Ki``. Outputs are pedal fractions in
    ``[0, 1]``. A PID whose mode is inactive is **reset** (integral and derivative
    memory cleared), so each press starts from the proportional action.
    """

    accel: Pid
    brake: Pid
    coast_band_mps: float = 0.25
    mode: int = field(default=COAST)

    @classmethod
    def from_config(cls, cfg: ControllerConfig) -> PedalController:
        a, b = cfg.accel_pid, cfg.brake_pid
        return cls(Pid(a.kp, a.ki, a.kd), Pid(b.kp, b.ki, b.kd), cfg.coast_band_mps)

    def update(self, v_cmd_mps: float, speed_mps: float, dt_s: float) -> tuple[float, float]:
        """Return ``(accelerator_target, brake_target)`` pedal fractions for one sample."""
        error = v_cmd_mps - speed_mps
        mode = pedal_mode(error, self.coast_band_mps)
        if mode != self.mode:
            if self.mode == ACCELERATE:
                self.accel.reset()
            elif self.mode == BRAKE:
                self.brake.reset()
            self.mode = mode
        if mode == ACCELERATE:
            return self.accel.update(error, dt_s), 0.0
        if mode == BRAKE:
            return 0.0, self.brake.update(-error, dt_s)
        return 0.0, 0.0
