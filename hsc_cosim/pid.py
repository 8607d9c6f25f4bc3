"""A discrete PID with an output clamp and conditional-integration anti-windup."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class Pid:
    """PID on an error signal, output clamped to ``[out_min, out_max]``.

    Anti-windup by conditional integration: the integrator is held whenever the
    unclamped output is saturated and integrating would drive it further into
    saturation. The derivative is the backward difference of the error; it is zero
    on the first update after :meth:`reset`.
    """

    kp: float
    ki: float
    kd: float
    out_min: float = 0.0
    out_max: float = 1.0
    integral: float = 0.0
    _prev_error: float | None = None

    def reset(self) -> None:
        """Forget the integral and the previous error."""
        self.integral = 0.0
        self._prev_error = None

    def update(self, error: float, dt_s: float) -> float:
        """Advance one sample of length ``dt_s`` and return the clamped output."""
        deriv = 0.0 if self._prev_error is None else (error - self._prev_error) / dt_s
        self._prev_error = error
        candidate = self.integral + error * dt_s
        raw = self.kp * error + self.ki * candidate + self.kd * deriv
        if raw > self.out_max:
            out = self.out_max
            pushes_out = self.ki * error > 0.0
        elif raw < self.out_min:
            out = self.out_min
            pushes_out = self.ki * error < 0.0
        else:
            out = raw
            pushes_out = False
        if not pushes_out:
            self.integral = candidate
        return out
