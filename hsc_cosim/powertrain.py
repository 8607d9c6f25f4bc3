"""Pedal positions -> longitudinal force and acceleration of the ego car.

A point-mass passenger car: the accelerator commands a drive force limited by the
lowest gear, engine power and tyre traction; releasing it engages engine braking;
the brake pedal commands a friction brake force; rolling resistance and
aerodynamic drag oppose motion. Drive and brake forces reach the wheels through
first-order actuator lags. The paper's simulator (IPG CarMaker) is not specified
further; the defaults in :class:`hsc_cosim.config.VehicleConfig` are a mid-size car.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hsc_cosim.config import VehicleConfig

G_MPS2 = 9.81


@dataclass(slots=True)
class PowertrainState:
    """Lagged actuator forces and speed of the ego car."""

    speed_mps: float = 0.0
    drive_force_n: float = 0.0
    brake_force_n: float = 0.0
    accel_mps2: float = 0.0


def available_drive_force_n(cfg: VehicleConfig, speed_mps: float) -> float:
    """Largest wheel force: min of lowest-gear force, ``P / v`` and ``mu m g share``."""
    traction = cfg.tyre_mu * cfg.mass_kg * G_MPS2 * cfg.driven_axle_load_share
    power_limited = cfg.max_power_w / max(speed_mps, 0.1)
    return min(cfg.max_drive_force_n, power_limited, traction)


def drive_force_target_n(cfg: VehicleConfig, accelerator_frac: float, speed_mps: float) -> float:
    """Engine force at the wheels: blend of full drive and engine braking.

    ``F = a * F_max(v) - (1 - a) * F_eb min(1, v / v_ref)``: at a released pedal the
    engine brakes (fading to zero at standstill), at a full pedal it delivers all it can.
    """
    engine_brake = cfg.engine_brake_force_n * min(1.0, speed_mps / cfg.engine_brake_ref_speed_mps)
    f_max = available_drive_force_n(cfg, speed_mps)
    return accelerator_frac * f_max - (1.0 - accelerator_frac) * engine_brake


def resistance_force_n(cfg: VehicleConfig, speed_mps: float) -> float:
    """Rolling resistance plus aerodynamic drag (zero at standstill)."""
    if speed_mps <= 0.0:
        return 0.0
    rolling = cfg.rolling_resistance * cfg.mass_kg * G_MPS2
    return rolling + 0.5 * cfg.air_density_kgpm3 * cfg.drag_area_m2 * speed_mps * speed_mps


def pedals_for_accel(
    cfg: VehicleConfig, speed_mps: float, accel_mps2: float
) -> tuple[float, float]:
    """Steady-state ``(accelerator, brake)`` fractions that give ``accel_mps2`` at a speed.

    The inverse of :func:`powertrain_step` without its lags: a driver's internal model
    of the car. Between full engine braking and zero drive force the accelerator is
    blended; decelerations beyond engine braking plus resistance need the brake.
    """
    needed = cfg.mass_kg * accel_mps2 + resistance_force_n(cfg, speed_mps)
    engine_brake = cfg.engine_brake_force_n * min(1.0, speed_mps / cfg.engine_brake_ref_speed_mps)
    if needed >= -engine_brake:
        f_max = available_drive_force_n(cfg, speed_mps)
        return min((needed + engine_brake) / (f_max + engine_brake), 1.0), 0.0
    brake = (-needed - engine_brake) / (cfg.mass_kg * cfg.max_brake_decel_mps2)
    return 0.0, min(brake, 1.0)


def lag_gain(dt_s: float, tau_s: float) -> float:
    """Exact discretisation of a first-order lag: the fraction of the step covered."""
    return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)


def powertrain_step(
    cfg: VehicleConfig,
    state: PowertrainState,
    accelerator_frac: float,
    brake_frac: float,
    dt_s: float,
) -> PowertrainState:
    """Advance the car by ``dt_s`` under the given pedal fractions.

    Actuator forces follow their targets through exact first-order lags; the speed is
    integrated with explicit Euler and never goes below zero (a braked car at rest
    stays at rest: brakes and engine braking cannot push it backwards).
    """
    v = state.speed_mps
    drive = state.drive_force_n + lag_gain(dt_s, cfg.drive_lag_s) * (
        drive_force_target_n(cfg, accelerator_frac, v) - state.drive_force_n
    )
    brake_target = brake_frac * cfg.mass_kg * cfg.max_brake_decel_mps2
    brake = state.brake_force_n + lag_gain(dt_s, cfg.brake_lag_s) * (
        brake_target - state.brake_force_n
    )
    net = drive - brake - resistance_force_n(cfg, v)
    accel = net / cfg.mass_kg
    v_next = v + accel * dt_s
    if v_next < 0.0:
        v_next = 0.0
        accel = -v / dt_s
    return PowertrainState(v_next, drive, brake, accel)
