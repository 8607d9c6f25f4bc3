"""A discrete PID with an output clamp and conditional-integration anti-windup."""

from __future__ import annotations

import math

from hsc_cosim.models.kernels import njit


@njit(cache=True)
def pid_update(
    error: float,
    dt_s: float,
    kp: float,
    ki: float,
    kd: float,
    integral: float,
    prev_error: float,
    out_min: float = 0.0,
    out_max: float = 1.0,
) -> tuple[float, float]:
    """One PID sample; return ``(output, integral)`` (the PIDs of paper eq. 3).

    ``prev_error`` NaN means a fresh PID (after a reset): no derivative action. The
    output is clamped to ``[out_min, out_max]``; anti-windup by conditional
    integration: the integrator is held whenever the unclamped output is saturated
    and integrating would drive it further into saturation.
    """
    deriv = 0.0 if math.isnan(prev_error) else (error - prev_error) / dt_s
    candidate = integral + error * dt_s
    raw = kp * error + ki * candidate + kd * deriv
    if raw > out_max:
        return out_max, candidate if ki * error <= 0.0 else integral
    if raw < out_min:
        return out_min, candidate if ki * error >= 0.0 else integral
    return raw, candidate
