"""Where the ego's pedal positions come from.

A pedal source receives, every co-simulation sub-step, the controller's target pedal
positions and what a driver would perceive, and returns the actual accelerator and
brake positions (fractions of full travel, 0..1). The step loop only knows this
protocol, so the automation, a synthetic driver on a haptic pedal, a recorded trace or
a live device plug in without touching it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np

from hsc_cosim.config import PedalConfig
from hsc_cosim.driver import SyntheticDriver
from hsc_cosim.haptic_pedal import PedalState, haptic_stiffness, pedal_step
from hsc_cosim.powertrain import lag_gain


class PedalSource(Protocol):
    """Protocol of every pedal source.

    Attributes ``accelerator_force_n`` and ``brake_force_n`` hold the pedal forces of
    the last update where the source models them, NaN otherwise;
    ``accelerator_stiffness_n_per_rad`` the accelerator's stiffness (eq. 4) or NaN;
    ``driver_brake`` the brake position the human applies (0 while the automation
    drives, NaN without a human).
    """

    accelerator_force_n: float
    brake_force_n: float
    accelerator_stiffness_n_per_rad: float
    driver_brake: float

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
        self._gain_dt_s = math.nan
        self._gain = 1.0
        self.accelerator = 0.0
        self.brake = 0.0
        self.accelerator_force_n = math.nan
        self.brake_force_n = math.nan
        self.accelerator_stiffness_n_per_rad = math.nan
        self.driver_brake = math.nan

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
        if dt_s != self._gain_dt_s:
            self._gain_dt_s = dt_s
            self._gain = lag_gain(dt_s, self.servo_tau_s)
        g = self._gain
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
        self.accelerator_stiffness_n_per_rad = math.nan
        self.driver_brake = math.nan

    def update(self, *_: float) -> tuple[float, float]:
        """Ignore targets and perception; return the fixed positions."""
        return self.accelerator, self.brake


ACCELERATOR, BRAKE = "accelerator", "brake"


class DriverPedals:
    """A synthetic driver's foot on the pedals: manual (``haptic=False``) or haptic.

    The foot is a neuromuscular admittance around the driver's intended angle
    ``S_int``: ``F_foot = K S_int + k_f (S_int - S) - b_f v`` (the feedforward ``K S_int``
    is the force the driver has learned the passive pedal needs). The accelerator
    is the spring-damper of eq. 5; with ``haptic`` its stiffness is eq. 4 around the
    controller's target, so the pedal settles where foot and pedal forces balance.
    The foot rests on one pedal and needs ``pedal_switch_s`` to move to the other.
    """

    def __init__(
        self, driver: SyntheticDriver, cfg: PedalConfig, haptic: bool, switch_s: float
    ) -> None:
        self.driver = driver
        self.cfg = cfg
        self.haptic = haptic
        self.switch_s = switch_s
        self._foot_k = driver.p.foot_stiffness_n_per_rad
        self._foot_b_acc = self._foot_damping(
            cfg.accelerator_stiffness_n_per_rad, cfg.accelerator_damping_n_s_per_rad
        )
        self._foot_b_brk = self._foot_damping(
            cfg.brake_stiffness_n_per_rad, cfg.brake_damping_n_s_per_rad
        )
        self.foot = ACCELERATOR
        self._switch_left_s = 0.0
        self.acc = PedalState()
        self.brk = PedalState()
        self.accelerator_force_n = 0.0
        self.brake_force_n = 0.0
        self.accelerator_stiffness_n_per_rad = cfg.accelerator_stiffness_n_per_rad
        self.driver_brake = 0.0

    def _foot_damping(self, pedal_k: float, pedal_b: float) -> float:
        """Foot damping that gives pedal plus foot the driver's damping ratio."""
        m = self.cfg.inertia_n_s2_per_rad
        zeta = self.driver.cfg.foot_damping_ratio
        return max(2.0 * zeta * math.sqrt((pedal_k + self._foot_k) * m) - pedal_b, 0.0)

    def _press(
        self, state: PedalState, k: float, k_learned: float, b: float, foot_b: float,
        s_int: float, dt_s: float,
    ) -> PedalState:  # fmt: skip
        """One pedal under the foot's admittance around ``s_int`` (no foot when 0)."""
        kf, bf = (self._foot_k, foot_b) if s_int > 0.0 else (0.0, 0.0)
        m, travel = self.cfg.inertia_n_s2_per_rad, self.cfg.travel_rad
        return pedal_step(state, k, b, m, (k_learned + kf) * s_int, kf, bf, travel, dt_s)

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
        self.driver.observe(gap_m, speed_mps, leader_speed_mps)
        acc_int, brk_int = self.driver.intended_pedals()
        if self.haptic:
            k = self.cfg.accelerator_stiffness_n_per_rad
            self.driver.feel_stiffness(self.accelerator_stiffness_n_per_rad / k - 1.0, dt_s)
        return self.actuate(acc_int, brk_int, accelerator_target, dt_s)

    def actuate(
        self, acc_int: float, brk_int: float, accelerator_target: float, dt_s: float
    ) -> tuple[float, float]:
        """Move the foot towards the intended positions for ``dt_s``."""
        cfg = self.cfg
        travel = cfg.travel_rad
        wanted = BRAKE if brk_int > 0.0 else ACCELERATOR
        if wanted != self.foot and self._switch_left_s <= 0.0:
            self._switch_left_s = self.switch_s
            self.foot = wanted
        on_pedal = self._switch_left_s <= 0.0
        self._switch_left_s -= dt_s
        s_acc = acc_int * travel if on_pedal and self.foot == ACCELERATOR else 0.0
        s_brk = brk_int * travel if on_pedal and self.foot == BRAKE else 0.0

        k = cfg.accelerator_stiffness_n_per_rad
        if self.haptic:
            k_hc = haptic_stiffness(
                self.acc.angle_rad,
                accelerator_target * travel,
                k,
                cfg.kh_release_n_per_rad2,
                cfg.kh_press_n_per_rad2,
                cfg.min_stiffness_n_per_rad,
            )
        else:
            k_hc = k
        self.acc = self._press(
            self.acc, k_hc, k, cfg.accelerator_damping_n_s_per_rad, self._foot_b_acc, s_acc, dt_s
        )
        kb = cfg.brake_stiffness_n_per_rad
        self.brk = self._press(
            self.brk, kb, kb, cfg.brake_damping_n_s_per_rad, self._foot_b_brk, s_brk, dt_s
        )
        self.accelerator_stiffness_n_per_rad = k_hc
        self.accelerator_force_n = k_hc * self.acc.angle_rad
        self.brake_force_n = kb * self.brk.angle_rad
        acc, brk = self.acc.angle_rad / travel, self.brk.angle_rad / travel
        self.driver_brake = brk
        return acc, brk


class MonitoredAutomation:
    """Full automation supervised by a driver whose feet rest off the pedals.

    The driver checks for danger every sub-step (:meth:`SyntheticDriver.hazard`);
    after a detection they intervene once their takeover time (scaled by their
    attention at the detection) has passed, braking at least as hard as the
    kinematics demand. From then on the driver's pedals override the automation
    for the rest of the session (the automation disengages, as an ACC does).
    """

    def __init__(self, automation: AutomatedPedals, manual: DriverPedals) -> None:
        self.automation = automation
        self.manual = manual
        self.detected_s = math.nan
        self.intervene_s = math.nan
        self.intervened = False
        self.accelerator_force_n = math.nan
        self.brake_force_n = math.nan
        self.accelerator_stiffness_n_per_rad = math.nan
        self.driver_brake = 0.0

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
        driver = self.manual.driver
        if self.intervened:
            out = self.manual.update(
                t_s, dt_s, accelerator_target, brake_target, gap_m, speed_mps, leader_speed_mps
            )
            self.accelerator_force_n = self.manual.accelerator_force_n
            self.brake_force_n = self.manual.brake_force_n
            self.driver_brake = self.manual.driver_brake
            return out
        driver.observe(gap_m, speed_mps, leader_speed_mps)
        if math.isnan(self.detected_s) and driver.hazard():
            self.detected_s = t_s
            scale = math.exp(driver.p.attention_drift * driver.attention.x)
            self.intervene_s = t_s + driver.p.takeover_time_s * scale
        if t_s >= self.intervene_s:
            self.intervened = True
            driver.intervening = True
            self.manual.foot = BRAKE
        return self.automation.update(
            t_s, dt_s, accelerator_target, brake_target, gap_m, speed_mps, leader_speed_mps
        )


class TracePedals:
    """A recorded pedal trace (CSV ``t_s, accelerator, brake``) replayed by time.

    Positions are linearly interpolated and held after the last sample.
    """

    def __init__(self, t_s: np.ndarray, accelerator: np.ndarray, brake: np.ndarray) -> None:
        self.t_s, self.acc, self.brk = t_s, accelerator, brake
        self.accelerator_force_n = math.nan
        self.brake_force_n = math.nan
        self.accelerator_stiffness_n_per_rad = math.nan
        self.driver_brake = math.nan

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

    def update(self, t_s: float, *_: float) -> tuple[float, float]:
        acc = float(np.interp(t_s, self.t_s, self.acc))
        brk = float(np.interp(t_s, self.t_s, self.brk))
        self.driver_brake = brk
        return acc, brk
