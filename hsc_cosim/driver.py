"""Synthetic human drivers and the participant population.

A driver perceives gap, closing speed and own speed with a reaction delay and slowly
varying estimation errors (Treiber, Kesting & Helbing 2006, the Human Driver Model),
extrapolates the delayed gap over part of the delay (temporal anticipation), chooses an
intended acceleration with a personal IDM (Treiber, Hennecke & Helbing 2000) and turns it
into intended pedal positions with an internal model of the car
(:func:`hsc_cosim.powertrain.pedals_for_accel`), plus motor noise. The foot that moves the
pedals is in :mod:`hsc_cosim.pedal_sources`.

Within a session people vary: the estimation errors, the pedal noise and the attention
(which scales the reaction delay) are Ornstein-Uhlenbeck processes of the session's
generator. Between people, the parameters are drawn by :func:`participant`.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields

import numpy as np

from hsc_cosim.config import Dist, DriverConfig, PopulationConfig, VehicleConfig
from hsc_cosim.powertrain import pedals_for_accel


@dataclass(frozen=True, slots=True)
class DriverParams:
    """One participant: the parameters that differ between people (units in the names)."""

    reaction_time_s: float
    takeover_time_s: float
    desired_speed_factor: float
    time_headway_s: float
    min_gap_m: float
    max_accel_mps2: float
    comfort_decel_mps2: float
    anticipation: float
    gap_error_rel: float
    foot_stiffness_n_per_rad: float
    alarm_ttc_s: float
    pedal_noise_frac: float
    attention_drift: float
    cue_learning_rate_per_s: float


PARAMETERS: tuple[str, ...] = tuple(f.name for f in fields(DriverParams))


def draw(dist: Dist, seed: int, name: str, k: int) -> float:
    """The ``k``-th (1-based) draw of ``dist`` inside ``[lo, hi]`` (rejection sampling).

    The generator is seeded by ``(seed, crc32(name))``, so a parameter's draws do not
    depend on the other parameters or on how many participants are drawn.
    """
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    accepted = 0
    while True:
        z = rng.standard_normal(64)
        x = dist.center * np.exp(dist.spread * z) if dist.kind == "lognormal" else (
            dist.center + dist.spread * z
        )
        ok = x[(x >= dist.lo) & (x <= dist.hi)]
        if accepted + ok.size >= k:
            return float(ok[k - accepted - 1])
        accepted += ok.size


def participant(pop: PopulationConfig, k: int, seed: int | None = None) -> DriverParams:
    """Participant ``k`` (1-based) of the population seeded by ``seed`` (default ``pop.seed``)."""
    if k < 1:
        raise ValueError("participants are numbered from 1")
    s = pop.seed if seed is None else seed
    return DriverParams(**{name: draw(getattr(pop, name), s, name, k) for name in PARAMETERS})


def idm_accel(
    gap_m: float,
    speed_mps: float,
    leader_speed_mps: float,
    desired_speed_mps: float,
    time_headway_s: float,
    min_gap_m: float,
    max_accel_mps2: float,
    comfort_decel_mps2: float,
    delta: float = 4.0,
) -> float:
    """Intelligent Driver Model acceleration (Treiber, Hennecke & Helbing 2000, eq. 1-2).

    ``a [1 - (v/v0)^delta - (s*/s)^2]`` with
    ``s* = s0 + max(0, v T + v (v - v_l) / (2 sqrt(a b)))``; the gap is floored at 0.1 m.
    """
    v = max(speed_mps, 0.0)
    dyn = v * time_headway_s + v * (v - leader_speed_mps) / (
        2.0 * math.sqrt(max_accel_mps2 * comfort_decel_mps2)
    )
    s_star = min_gap_m + max(0.0, dyn)
    free = (v / desired_speed_mps) ** delta
    return max_accel_mps2 * (1.0 - free - (s_star / max(gap_m, 0.1)) ** 2)


class _Ou:
    """Unit-variance Ornstein-Uhlenbeck process sampled every ``dt_s`` (exact update)."""

    __slots__ = ("_block", "_i", "_phi", "_q", "_rng", "x")

    def __init__(self, rng: np.random.Generator, correlation_s: float, dt_s: float) -> None:
        self._rng = rng
        self._phi = math.exp(-dt_s / correlation_s)
        self._q = math.sqrt(1.0 - self._phi * self._phi)
        self._block: list[float] = rng.standard_normal(4096).tolist()
        self._i = 0
        self.x = float(rng.standard_normal())

    def step(self) -> float:
        if self._i == 4096:
            self._block = self._rng.standard_normal(4096).tolist()
            self._i = 0
        self.x = self._phi * self.x + self._q * self._block[self._i]
        self._i += 1
        return self.x


class SyntheticDriver:
    """Perception, decision and intended pedal positions of one participant.

    Call :meth:`observe` every co-simulation sub-step with the true state, then
    :meth:`intended_pedals`. :meth:`hazard` is the supervising driver's danger check.
    """

    def __init__(
        self,
        params: DriverParams,
        cfg: DriverConfig,
        vehicle: VehicleConfig,
        speed_limit_mps: float,
        dt_s: float,
        rng: np.random.Generator,
    ) -> None:
        self.p = params
        self.cfg = cfg
        self.vehicle = vehicle
        self.dt_s = dt_s
        self.desired_speed_mps = params.desired_speed_factor * speed_limit_mps
        self._min_desired_mps = min(
            cfg.min_desired_speed_factor * speed_limit_mps, self.desired_speed_mps
        )
        self._gap_err = _Ou(rng, cfg.noise_correlation_s, dt_s)
        self._dv_err = _Ou(rng, cfg.noise_correlation_s, dt_s)
        self.attention = _Ou(rng, cfg.attention_correlation_s, dt_s)
        self._pedal_err = _Ou(rng, cfg.pedal_noise_correlation_s, dt_s)
        longest = params.reaction_time_s * math.exp(3.0 * params.attention_drift)
        self._n = math.ceil(longest / dt_s) + 2
        self._gap = [0.0] * self._n
        self._v = [0.0] * self._n
        self._vl = [0.0] * self._n
        self._k = -1
        self._v_prev = 0.0
        self.accel_felt_mps2 = 0.0
        self.intervening = False

    def feel_stiffness(self, relative_increase: float, dt_s: float) -> None:
        """Learn from a pedal that pushes back: lower the desired speed.

        A stiffening beyond the just-noticeable fraction ``stiffness_jnd`` tells the driver
        the car should slow down; the desired speed decays at ``cue_learning_rate_per_s``
        times the noticed excess, down to ``min_desired_speed_factor`` of the limit.
        """
        excess = relative_increase - self.cfg.stiffness_jnd
        if excess > 0.0:
            v0 = self.desired_speed_mps * math.exp(-self.p.cue_learning_rate_per_s * excess * dt_s)
            self.desired_speed_mps = max(v0, self._min_desired_mps)

    def delay_s(self) -> float:
        """Current reaction delay: the personal one scaled by the drifting attention."""
        return self.p.reaction_time_s * math.exp(self.p.attention_drift * self.attention.x)

    def observe(self, gap_m: float, speed_mps: float, leader_speed_mps: float) -> None:
        """Perceive the true state now (with estimation errors) into the delay line."""
        self._k += 1
        i = self._k % self._n
        gap_seen = gap_m * math.exp(self.p.gap_error_rel * self._gap_err.step())
        dv_err = gap_m * self.cfg.speed_error_inv_ttc * self._dv_err.step()
        self._gap[i] = gap_seen
        self._v[i] = speed_mps
        self._vl[i] = leader_speed_mps + dv_err
        self.attention.step()
        self.accel_felt_mps2 = (speed_mps - self._v_prev) / self.dt_s
        self._v_prev = speed_mps

    def perceived(self) -> tuple[float, float, float]:
        """``(gap, own speed, leader speed)`` as the driver acts on them now.

        The delayed perception, with the gap extrapolated over ``anticipation`` times
        the delay at the delayed closing speed.
        """
        delay = self.delay_s()
        lag = min(round(delay / self.dt_s), self._k, self._n - 1)
        i = (self._k - lag) % self._n
        gap, v, vl = self._gap[i], self._v[i], self._vl[i]
        gap += self.p.anticipation * delay * (vl - v)
        return gap, v, max(vl, 0.0)

    def intended_accel(self) -> float:
        """The acceleration the driver wants (personal IDM on the perceived state).

        While intervening after a hazard, at least the kinematic deceleration that
        matches the leader's speed within the gap (``dv^2 / 2 s``), never less than the
        comfortable one, until the perceived closing speed is gone.
        """
        p = self.p
        gap, v, vl = self.perceived()
        a = idm_accel(
            gap,
            v,
            vl,
            self.desired_speed_mps,
            p.time_headway_s,
            p.min_gap_m,
            p.max_accel_mps2,
            p.comfort_decel_mps2,
            self.cfg.idm_delta,
        )
        if self.intervening:
            if v <= vl:
                self.intervening = False
            else:
                needed = (v - vl) ** 2 / (2.0 * max(gap, 0.1))
                a = min(a, -max(p.comfort_decel_mps2, 1.5 * needed))
        return a

    def intended_pedals(self) -> tuple[float, float]:
        """Intended ``(accelerator, brake)`` fractions, with motor noise on the accelerator."""
        _, v, _ = self.perceived()
        acc, brake = pedals_for_accel(self.vehicle, v, self.intended_accel())
        noise = self.p.pedal_noise_frac * self._pedal_err.step()
        if acc > 0.0:
            acc = min(max(acc + noise, 0.0), 1.0)
        return acc, brake

    def hazard(self) -> bool:
        """Supervisor's danger check on the latest perception (no delay: detection).

        Danger is perceived when the car closes in on its leader with a time to
        collision below ``alarm_ttc_s`` and does not slow down.
        """
        i = self._k % self._n
        closing = self._v[i] - self._vl[i]
        if closing <= 0.0 or self.accel_felt_mps2 < 0.0:
            return False
        return self._gap[i] / closing < self.p.alarm_ttc_s
