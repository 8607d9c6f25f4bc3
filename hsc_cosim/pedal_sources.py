"""Pedal positions from outside the chain: a recorded trace, fixed positions.

A :class:`PedalInput` is read once per co-simulation sub-step by
:class:`hsc_cosim.chain.SingleCar` (the chain's ``EXTERNAL`` pedals); the live pedal
of :mod:`hsc_cosim.live` is one too. The automation and the synthetic drivers are the
chain's own pedal kinds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np


class PedalInput(Protocol):
    """Pedal positions from outside the chain, read once per sub-step.

    ``in_control`` False lets the automation drive (a live driver who has not yet
    intervened); ``accelerator_force_n``, ``brake_force_n`` and ``driver_brake`` (the
    brake position the human applies) are recorded as given, NaN where unknown.
    """

    in_control: bool
    accelerator_force_n: float
    brake_force_n: float
    driver_brake: float

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        """Return ``(accelerator, brake)`` fractions for the sub-step starting at ``t_s``."""
        ...


class ConstantPedals:
    """Pedals held at fixed positions (tests, coast-down and full-brake experiments)."""

    def __init__(self, accelerator: float = 0.0, brake: float = 0.0) -> None:
        self.accelerator, self.brake = accelerator, brake
        self.in_control = True
        self.accelerator_force_n = self.brake_force_n = self.driver_brake = math.nan

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        return self.accelerator, self.brake


class TracePedals:
    """A recorded pedal trace (CSV ``t_s, accelerator, brake``) replayed by time.

    Positions are linearly interpolated and held after the last sample.
    """

    def __init__(self, t_s: np.ndarray, accelerator: np.ndarray, brake: np.ndarray) -> None:
        self.t_s, self.acc, self.brk = t_s, accelerator, brake
        self.in_control = True
        self.accelerator_force_n = self.brake_force_n = self.driver_brake = math.nan

    @classmethod
    def from_csv(cls, path: str | Path) -> TracePedals:
        """Read and check a trace; a bad file raises ``ValueError`` with one line."""
        import pandas as pd

        try:
            df = pd.read_csv(path)
        except (OSError, ValueError) as err:
            raise ValueError(f"{path}: cannot read pedal trace ({err})") from None
        missing = {"t_s", "accelerator", "brake"} - set(df.columns)
        if missing:
            raise ValueError(f"{path}: pedal trace lacks column(s) {sorted(missing)}")
        try:
            cols = [df[c].to_numpy(dtype=float) for c in ("t_s", "accelerator", "brake")]
        except ValueError:
            raise ValueError(f"{path}: pedal trace has non-numeric values") from None
        t, acc, brk = cols
        if t.size == 0 or not np.isfinite(np.concatenate(cols)).all():
            raise ValueError(f"{path}: pedal trace is empty or has missing values")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{path}: pedal trace t_s must increase strictly")
        if min(acc.min(), brk.min()) < 0 or max(acc.max(), brk.max()) > 1:
            raise ValueError(f"{path}: pedal positions must lie in [0, 1]")
        return cls(t, acc, brk)

    def read(self, t_s: float, dt_s: float = 0.0) -> tuple[float, float]:
        acc = float(np.interp(t_s, self.t_s, self.acc))
        brk = float(np.interp(t_s, self.t_s, self.brk))
        self.driver_brake = brk
        return acc, brk
