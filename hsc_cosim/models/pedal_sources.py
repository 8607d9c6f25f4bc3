"""Pedal positions from outside the chain: a recorded trace, fixed positions.

A :class:`PedalInput` is read once per co-simulation sub-step by
:class:`hsc_cosim.models.chain.SingleCar` (the chain's ``EXTERNAL`` pedals); the live pedal
of :mod:`hsc_cosim.lab.live` is one too. The automation and the synthetic drivers are the
chain's own pedal kinds.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Protocol

import numpy as np

log = logging.getLogger("hsc_cosim.pedals")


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

    kind = "constant"

    def __init__(self, accelerator: float = 0.0, brake: float = 0.0) -> None:
        self.accelerator, self.brake = accelerator, brake
        self.in_control = True
        self.accelerator_force_n = self.brake_force_n = self.driver_brake = math.nan

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        return self.accelerator, self.brake


TRACE_COLUMNS = ("t_s", "accelerator", "brake")
MAX_TRACE_BYTES = 200_000_000


class TracePedals:
    """A recorded pedal trace (CSV with columns ``t_s,accelerator,brake``) replayed by time.

    Positions are linearly interpolated between samples. The trace must cover the
    session, from its first step to its duration (:attr:`start_s`, :attr:`end_s`,
    checked by the caller); a session that runs past its last sample (after the silent
    failure) ends there.
    """

    name = "TracePedals"
    kind = "trace"

    def __init__(self, t_s: np.ndarray, accelerator: np.ndarray, brake: np.ndarray) -> None:
        self.t_s, self.acc, self.brk = t_s, accelerator, brake
        self.in_control = True
        self.accelerator_force_n = self.brake_force_n = self.driver_brake = math.nan
        self.ignored_columns: tuple[str, ...] = ()

    @property
    def start_s(self) -> float:
        """Time of the first sample."""
        return float(self.t_s[0])

    @property
    def end_s(self) -> float:
        """Time of the last sample."""
        return float(self.t_s[-1])

    @classmethod
    def from_csv(cls, path: str | Path) -> TracePedals:
        """Read and check a trace; a bad file raises ``ValueError`` with one line.

        Column names may carry spaces (``t_s, accelerator, brake``); other columns (an
        ``ego.csv`` of an earlier run, say) are ignored and listed in
        :attr:`ignored_columns`. Times must be finite, at least 0 and strictly
        increasing, positions fractions in [0, 1], and there must be two samples.
        """
        import pandas as pd

        try:
            if not Path(path).is_file():  # a FIFO or a device may never end
                raise ValueError("not a regular file" if Path(path).exists() else "no such file")
            if Path(path).stat().st_size > MAX_TRACE_BYTES:
                raise ValueError(f"larger than {MAX_TRACE_BYTES} bytes")
            df = pd.read_csv(path, skipinitialspace=True)
        except (OSError, ValueError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or str(err).splitlines()[0]
            raise ValueError(f"{path}: cannot read pedal trace ({reason})") from None
        df.columns = [str(c).strip() for c in df.columns]
        missing = [c for c in TRACE_COLUMNS if c not in df.columns]
        if missing:
            raise ValueError(
                f"{path}: pedal trace lacks column(s) {missing} (header: t_s,accelerator,brake)"
            )
        numeric = all(
            pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
            for c in TRACE_COLUMNS
        )
        if not numeric:
            raise ValueError(f"{path}: pedal trace has non-numeric values (true/false, text)")
        cols = [df[c].to_numpy(dtype=float) for c in TRACE_COLUMNS]
        t, acc, brk = cols
        if t.size < 2:
            raise ValueError(f"{path}: pedal trace needs two or more rows")
        bad = np.flatnonzero(~np.isfinite(np.column_stack(cols)).all(axis=1))
        if bad.size:
            raise ValueError(
                f"{path}: pedal trace line {bad[0] + 2} has a missing or non-finite value"
            )
        if t[0] < 0 or t[-1] > 1e6:
            raise ValueError(f"{path}: pedal trace t_s must lie in [0, 1e6] s")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{path}: pedal trace t_s must increase strictly")
        if min(acc.min(), brk.min()) < 0 or max(acc.max(), brk.max()) > 1:
            raise ValueError(f"{path}: pedal positions must lie in [0, 1]")
        trace = cls(t, acc, brk)
        trace.ignored_columns = tuple(c for c in df.columns if c not in TRACE_COLUMNS)
        return trace

    def read(self, t_s: float, dt_s: float = 0.0) -> tuple[float, float]:
        acc = float(np.interp(t_s, self.t_s, self.acc))
        brk = float(np.interp(t_s, self.t_s, self.brk))
        self.driver_brake = brk
        return acc, brk


class Supervised:
    """Full automation supervised through another pedal input, which can intervene.

    Until the inner input presses a pedal beyond ``threshold`` the automation drives
    (``in_control`` False); from then on the inner input does (the automation
    disengages, as an ACC does). A live pedal (:class:`hsc_cosim.lab.live.LivePedals`) in
    its safe state after a timeout does not count as a press. Other attributes (the
    live pedal's timing, timeouts) are the inner input's.
    """

    def __init__(self, inner: PedalInput, threshold: float = 0.05) -> None:
        self.inner, self.threshold = inner, threshold
        self.name = f"Supervised{getattr(inner, 'name', type(inner).__name__)}"
        self.kind = getattr(inner, "kind", "constant")
        self.in_control = False
        self.intervened_s = math.nan
        self.accelerator_force_n = self.brake_force_n = math.nan
        self.driver_brake = 0.0

    def __getattr__(self, name: str) -> object:
        return getattr(self.__dict__["inner"], name)

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        inner = self.inner
        human = inner.read(t_s, dt_s)
        self.driver_brake = inner.driver_brake
        self.accelerator_force_n, self.brake_force_n = (
            inner.accelerator_force_n,
            inner.brake_force_n,
        )
        pressed = not getattr(inner, "in_timeout", False) and max(human) > self.threshold
        if not self.in_control and pressed:
            self.in_control = True
            self.intervened_s = t_s
            log.warning("t = %.2f s: the driver intervenes: pedals are theirs", t_s)
        return human
