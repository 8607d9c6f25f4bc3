"""Powertrain and vehicle: steady speed, coast-down, full braking, traction limit."""

from typing import NamedTuple

import pytest

from hsc_cosim.models.powertrain import (
    available_drive_force_n,
    car_of,
    drive_force_target_n,
    powertrain_step,
    resistance_force_n,
)
from hsc_cosim.scenario.schema import VehicleConfig

CFG = VehicleConfig()
CAR = car_of(CFG)
DT = 0.01


class State(NamedTuple):
    speed_mps: float
    drive_force_n: float
    brake_force_n: float
    accel_mps2: float


def simulate(acc: float, brake: float, v0: float, seconds: float) -> list[State]:
    st = State(v0, 0.0, 0.0, 0.0)
    out = []
    for _ in range(round(seconds / DT)):
        st = State(*powertrain_step(CAR, *st[:3], acc, brake, DT))
        out.append(st)
    return out


def test_fixed_pedal_settles_at_force_balance():
    states = simulate(0.3, 0.0, 0.0, 900.0)
    v = states[-1].speed_mps
    assert abs(states[-1].accel_mps2) < 1e-6
    # drive force equals the resistances at the steady speed
    assert drive_force_target_n(CAR, 0.3, v) == pytest.approx(resistance_force_n(CAR, v), rel=1e-4)
    assert states[-2].speed_mps == pytest.approx(v, abs=1e-6)
    assert 10.0 < v < 40.0


def test_coast_down_on_engine_braking_and_stays_at_rest():
    states = simulate(0.0, 0.0, 7.0, 60.0)
    decel0 = -states[50].accel_mps2
    expected = (CFG.engine_brake_force_n + resistance_force_n(CAR, 7.0)) / CFG.mass_kg
    assert decel0 == pytest.approx(expected, rel=0.05)
    assert states[-1].speed_mps == 0.0
    assert min(s.speed_mps for s in states) >= 0.0


def test_full_brake_deceleration():
    states = simulate(0.0, 1.0, 20.0, 1.5)
    peak = -min(s.accel_mps2 for s in states)
    assert peak == pytest.approx(
        CFG.max_brake_decel_mps2
        + (CFG.engine_brake_force_n + resistance_force_n(CAR, 15)) / CFG.mass_kg,
        rel=0.05,
    )
    stop = simulate(0.0, 1.0, 20.0, 5.0)
    assert stop[-1].speed_mps == 0.0


def test_actuator_lag_delays_force():
    _, drive, _, _ = powertrain_step(CAR, 5.0, 0.0, 0.0, 1.0, 0.0, DT)
    target = drive_force_target_n(CAR, 1.0, 5.0)
    assert 0.0 < drive < 0.2 * target


def test_drive_force_limits():
    assert available_drive_force_n(CAR, 0.0) == CFG.max_drive_force_n
    assert available_drive_force_n(CAR, 40.0) == pytest.approx(CFG.max_power_w / 40.0)
    grip = VehicleConfig(tyre_mu=0.2)
    assert available_drive_force_n(car_of(grip), 1.0) == pytest.approx(0.2 * 1500 * 9.81 * 0.6)
