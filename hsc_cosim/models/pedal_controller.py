"""Accelerate / coast / brake selection (paper eq. 3).

The two PIDs (:func:`hsc_cosim.models.pid.pid_update`) and the reset of an inactive PID are
run by :mod:`hsc_cosim.models.chain`.
"""

from __future__ import annotations

from hsc_cosim.models.kernels import njit

ACCELERATE, COAST, BRAKE = 1, 0, -1


@njit(cache=True)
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
