"""The vectorised chain equals the single-car chain, car by car, on the same inputs."""

import numpy as np
import pytest

from hsc_cosim.config import PopulationConfig, Scenario
from hsc_cosim.cosim import EgoChain
from hsc_cosim.driver import SyntheticDriver, participant
from hsc_cosim.fleet import FleetChain, follower_stopper_speeds
from hsc_cosim.fleet_driver import FleetDrivers
from hsc_cosim.follower_stopper import follower_stopper_speed
from hsc_cosim.pedal_sources import AutomatedPedals, DriverPedals
from hsc_cosim.powertrain import PowertrainState


def test_follower_stopper_arrays_equal_scalar():
    rng = np.random.default_rng(1)
    gap, v, vl = rng.uniform(0, 40, 500), rng.uniform(0, 9, 500), rng.uniform(-1, 9, 500)
    vec = follower_stopper_speeds(gap, v, vl, 7.0, (4.5, 5.25, 6.0), (1.5, 1.0, 0.5))
    ref = [follower_stopper_speed(*x, 7.0) for x in zip(gap, v, vl, strict=True)]
    np.testing.assert_allclose(vec, ref, rtol=0, atol=1e-12)


def test_fleet_equals_single_car_chains():
    scn = Scenario()
    rng = np.random.default_rng(7)
    n, steps = 4, 900
    start = [0, 0, 100, 300]  # slots switched on at different steps
    fail_at = [600, 10**9, 700, 800]
    fleet = FleetChain(scn, n)
    singles = [EgoChain(scn, AutomatedPedals(scn.controller.pedal_servo_tau_s)) for _ in range(n)]
    gap = np.full(n, 15.0)
    leader = np.full(n, 4.0)
    for k in range(steps):
        for i in range(n):
            if k == start[i]:
                v0 = float(rng.uniform(2, 6))
                fleet.activate(np.array([i]), np.array([v0]))
                singles[i].state = PowertrainState(speed_mps=v0)
        leader = np.clip(leader + rng.normal(0, 0.3, n), 0, 8)
        failed = np.array([k >= f for f in fail_at])
        speeds_before = fleet.speed_mps.copy()
        fleet.step(gap, leader, failed)
        for i in range(n):
            if k >= start[i]:
                v = singles[i].step(0.0, float(gap[i]), float(leader[i]), bool(failed[i]))
                assert abs(fleet.speed_mps[i] - v) < 1e-9, (k, i)
                assert abs(fleet.accelerator[i] - singles[i].accelerator) < 1e-9
                assert abs(fleet.brake[i] - singles[i].brake) < 1e-9
            else:
                assert fleet.speed_mps[i] == speeds_before[i]  # inactive slots do not move
        gap = np.maximum(gap + (leader - fleet.speed_mps) * 0.1, 0.5)
    assert fleet.brake.max() >= 0.0 and fleet.speed_mps.max() > 4.0


@pytest.mark.parametrize("haptic", [False, True])
def test_fleet_drivers_equal_single_drivers(haptic):
    """Participants 1-3 as slots reproduce DriverPedals, noise blocks refilled included."""
    scn = Scenario()
    dt = scn.step_length_s / scn.substeps
    pop = PopulationConfig()
    n, steps = 3, 4400  # more than one block of 4096 draws
    fleet = FleetDrivers(n, scn.driver, scn.pedals, scn.vehicle, 7.0, dt, haptic)
    singles = []
    for k in range(1, n + 1):
        params = participant(pop, k)
        fleet.activate(k - 1, params, np.random.default_rng([9, k]))
        rng_k = np.random.default_rng([9, k])
        drv = SyntheticDriver(params, scn.driver, scn.vehicle, 7.0, dt, rng_k)
        singles.append(DriverPedals(drv, scn.pedals, haptic, scn.driver.pedal_switch_s))
    rng = np.random.default_rng(0)
    active = np.ones(n, dtype=bool)
    gap, v, vl = np.full(n, 20.0), np.full(n, 3.0), np.full(n, 4.0)
    used = np.zeros(2)
    for step in range(steps):
        target = rng.uniform(0, 1, n) * (rng.uniform(0, 1, n) > 0.3)
        acc, brk = fleet.update(active, target, gap, v, vl)
        for i, src in enumerate(singles):
            a_i, b_i = src.update(0.0, dt, target[i], 0.0, gap[i], v[i], vl[i])
            assert abs(acc[i] - a_i) < 1e-9 and abs(brk[i] - b_i) < 1e-9, (step, i)
        used = np.maximum(used, [acc.max(), brk.max()])
        vl = np.clip(vl + rng.normal(0, 0.05, n), 0, 8)
        v = np.clip(v + (acc - brk - 0.1) * 0.05, 0, 9)
        gap = np.clip(gap + (vl - v) * dt, 0.5, 60)
    assert fleet.desired.tolist() == pytest.approx([s.driver.desired_speed_mps for s in singles])
    assert used[0] > 0.2 and used[1] > 0.0  # both pedals were pressed
