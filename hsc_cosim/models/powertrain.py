"""Pedal positions -> longitudinal force and acceleration of an equipped car.

A point-mass passenger car: the accelerator commands a drive force limited by the
lowest gear, engine power and tyre traction; releasing it engages engine braking;
the brake pedal commands a friction brake force; rolling resistance and
aerodynamic drag oppose motion. Drive and brake forces reach the wheels through
first-order actuator lags. The paper's simulator (IPG CarMaker) is not specified
further; the defaults in :class:`hsc_cosim.scenario.schema.VehicleConfig` are a mid-size car.

The functions are compiled (numba) scalar models; :mod:`hsc_cosim.models.chain` calls them
for every equipped car. ``car`` is the :class:`Car` of :func:`car_of`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from hsc_cosim.models.kernels import njit
from hsc_cosim.scenario.schema import VehicleConfig

G_MPS2 = 9.81


class Car(NamedTuple):
    """The vehicle constants the models need (SI units, from :class:`VehicleConfig`)."""

    mass_kg: float
    max_power_w: float
    max_drive_force_n: float
    traction_n: float
    max_brake_decel_mps2: float
    engine_brake_force_n: float
    engine_brake_ref_speed_mps: float
    rolling_n: float
    drag_n_s2_per_m2: float
    drive_lag_s: float
    brake_lag_s: float


def car_of(cfg: VehicleConfig) -> Car:
    """The :class:`Car` of a vehicle configuration."""
    return Car(
        cfg.mass_kg,
        cfg.max_power_w,
        cfg.max_drive_force_n,
        cfg.tyre_mu * cfg.mass_kg * G_MPS2 * cfg.driven_axle_load_share,
        cfg.max_brake_decel_mps2,
        cfg.engine_brake_force_n,
        cfg.engine_brake_ref_speed_mps,
        cfg.rolling_resistance * cfg.mass_kg * G_MPS2,
        0.5 * cfg.air_density_kgpm3 * cfg.drag_area_m2,
        cfg.drive_lag_s,
        cfg.brake_lag_s,
    )


@njit(cache=True)
def available_drive_force_n(car: Car, speed_mps: float) -> float:
    """Largest wheel force: min of lowest-gear force, ``P / v`` and ``mu m g share``."""
    power_limited = car.max_power_w / max(speed_mps, 0.1)
    return min(car.max_drive_force_n, power_limited, car.traction_n)


@njit(cache=True)
def engine_brake_force_n(car: Car, speed_mps: float) -> float:
    """Engine braking at a released accelerator, fading to zero at standstill."""
    return car.engine_brake_force_n * min(1.0, speed_mps / car.engine_brake_ref_speed_mps)


@njit(cache=True)
def drive_force_target_n(car: Car, accelerator_frac: float, speed_mps: float) -> float:
    """Engine force at the wheels: blend of full drive and engine braking.

    ``F = a * F_max(v) - (1 - a) * F_eb min(1, v / v_ref)``: at a released pedal the
    engine brakes (fading to zero at standstill), at a full pedal it delivers all it can.
    """
    f_max = available_drive_force_n(car, speed_mps)
    return accelerator_frac * f_max - (1.0 - accelerator_frac) * engine_brake_force_n(
        car, speed_mps
    )


@njit(cache=True)
def resistance_force_n(car: Car, speed_mps: float) -> float:
    """Rolling resistance plus aerodynamic drag (zero at standstill)."""
    if speed_mps <= 0.0:
        return 0.0
    return car.rolling_n + car.drag_n_s2_per_m2 * speed_mps * speed_mps


@njit(cache=True)
def pedals_for_accel(car: Car, speed_mps: float, accel_mps2: float) -> tuple[float, float]:
    """Steady-state ``(accelerator, brake)`` fractions that give ``accel_mps2`` at a speed.

    The inverse of :func:`powertrain_step` without its lags: a driver's internal model
    of the car. Between full engine braking and zero drive force the accelerator is
    blended; decelerations beyond engine braking plus resistance need the brake.
    """
    needed = car.mass_kg * accel_mps2 + resistance_force_n(car, speed_mps)
    engine_brake = engine_brake_force_n(car, speed_mps)
    if needed >= -engine_brake:
        f_max = available_drive_force_n(car, speed_mps)
        return min((needed + engine_brake) / (f_max + engine_brake), 1.0), 0.0
    brake = (-needed - engine_brake) / (car.mass_kg * car.max_brake_decel_mps2)
    return 0.0, min(brake, 1.0)


@njit(cache=True)
def lag_gain(dt_s: float, tau_s: float) -> float:
    """Exact discretisation of a first-order lag: the fraction of the step covered."""
    return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)


@njit(cache=True)
def powertrain_step(
    car: Car,
    speed_mps: float,
    drive_force_n: float,
    brake_force_n: float,
    accelerator_frac: float,
    brake_frac: float,
    dt_s: float,
) -> tuple[float, float, float, float]:
    """Advance the car by ``dt_s``; return ``(speed, drive force, brake force, accel)``.

    Actuator forces follow their targets through exact first-order lags; the speed is
    integrated with explicit Euler and never goes below zero (a braked car at rest
    stays at rest: brakes and engine braking cannot push it backwards).
    """
    v = speed_mps
    drive = drive_force_n + lag_gain(dt_s, car.drive_lag_s) * (
        drive_force_target_n(car, accelerator_frac, v) - drive_force_n
    )
    brake_target = brake_frac * car.mass_kg * car.max_brake_decel_mps2
    brake = brake_force_n + lag_gain(dt_s, car.brake_lag_s) * (brake_target - brake_force_n)
    accel = (drive - brake - resistance_force_n(car, v)) / car.mass_kg
    v_next = v + accel * dt_s
    if v_next < 0.0:
        v_next = 0.0
        accel = -v / dt_s
    return v_next, drive, brake, accel
