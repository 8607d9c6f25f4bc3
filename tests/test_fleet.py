"""The vectorised chain equals the single-car chain, car by car, on the same inputs."""

import numpy as np

from hsc_cosim.config import Scenario
from hsc_cosim.cosim import EgoChain
from hsc_cosim.fleet import FleetChain, follower_stopper_speeds
from hsc_cosim.follower_stopper import follower_stopper_speed
from hsc_cosim.pedal_sources import AutomatedPedals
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
