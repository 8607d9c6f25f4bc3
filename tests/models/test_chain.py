"""The chain over many slots equals one-slot chains (the single car), slot by slot."""

import numpy as np
import pytest

from hsc_cosim.models.chain import Chain, SingleCar
from hsc_cosim.models.driver import participant
from hsc_cosim.models.pedal_sources import ConstantPedals
from hsc_cosim.models.slots import SIGNALS
from hsc_cosim.scenario.schema import RingScenario

# (kind, haptic, controller, participant, activation step, failure step, deactivation step)
CARS = [
    ("automated", False, True, 1, 0, 600, None),
    ("driver", False, False, 2, 0, None, None),
    ("driver", True, True, 3, 50, 700, None),
    ("supervised", False, True, 4, 100, 500, None),
    ("driver", True, True, 5, 0, None, 400),
    ("automated", False, True, 6, 300, None, None),
]


def activate(ch: Chain, slot: int, car, v0: float) -> None:
    kind, haptic, controller, k, *_ = car
    scn = RingScenario()
    rng = np.random.default_rng([11, k])
    ch.activate(slot, kind, v0, haptic, controller, participant(scn.population, k), rng, 7.0)


def test_many_slots_equal_single_cars():
    """Mixed kinds, switched on and off at different steps, through noise-block refills."""
    scn = RingScenario()
    n, steps = len(CARS), 1000  # 5000 sub-steps: every driver refills its 4096-draw blocks
    fleet = Chain(scn, n)
    singles = [Chain(scn, 1) for _ in range(n)]
    rng = np.random.default_rng(7)
    gap = np.full(n, 15.0)
    leader = np.full(n, 4.0)
    for k in range(steps):
        for i, car in enumerate(CARS):
            if k == car[4]:
                v0 = float(rng.uniform(2, 6))
                activate(fleet, i, car, v0)
                activate(singles[i], 0, car, v0)
            if k == car[6]:
                fleet.deactivate(i)
                singles[i].deactivate(0)
        leader = np.clip(leader + rng.normal(0, 0.3, n), 0, 8)
        failed = np.array([c[5] is not None and k >= c[5] for c in CARS])
        before = fleet.slots.copy()
        fleet.step(k * 0.1, gap, leader, failed)
        for i, one in enumerate(singles):
            one.step(k * 0.1, gap[i : i + 1], leader[i : i + 1], failed[i : i + 1])
            if not fleet.slots["active"][i]:
                assert fleet.slots[i].tobytes() == before[i].tobytes()  # switched off: frozen
                continue
            for name in SIGNALS:
                a, b = fleet.slots[name][i], one.slots[name][0]
                assert a == b or (np.isnan(a) and np.isnan(b)), (k, i, name)
        gap = np.maximum(gap + (leader - fleet.speed_mps) * 0.1, 0.5)
    s = fleet.slots
    assert s["intervened"][3]  # the supervisor took over after the failure
    assert s["brake"].max() >= 0.0 and s["speed_mps"].max() > 4.0
    assert (fleet.used[:, :3] < 4096).all() and fleet.used[1].max() > 0


def test_the_failed_sensor_reads_1000_m():
    ch = Chain(RingScenario(), 2)
    for i in range(2):
        ch.activate(i, "automated", 4.0)
    ch.step(0.0, np.array([8.0, 8.0]), np.array([4.0, 4.0]), np.array([False, True]))
    assert ch.sensed_gap_m[0] == pytest.approx(8.0 + (4.0 - ch.speed_mps[0]) * 0.02 * 4, abs=0.01)
    assert ch.sensed_gap_m[1] == 1000.0 and ch.v_cmd_mps[1] == 7.0


def test_external_pedals_and_haptic_stiffness():
    """A pedal input drives the car; on a haptic pedal the chain gives eq. 4's stiffness."""
    scn = RingScenario()
    ch = Chain(scn, 1)
    ch.activate(0, "external", 5.0, haptic=True)
    car = SingleCar(ch, ConstantPedals(0.8, 0.0))
    car.step(0.0, 5.0, 5.0, False)  # close behind: the controller wants the pedal released
    assert car.accelerator == 0.8 and car.accelerator_target == 0.0
    k, kh, travel = 100.0, 300.0, scn.pedals.travel_rad
    assert car.accelerator_stiffness_n_per_rad == pytest.approx(k + kh * 0.8 * travel)
    assert car.speed_mps > 5.0


def test_a_chain_that_takes_over_starts_from_the_cars_mean_speed():
    """A car SUMO drove before keeps its history: its running mean (the PI's and the
    adaptive U) starts at its mean speed so far, not at its speed at the take-over."""
    scn = RingScenario(controller={"kind": "pi_saturation", "window_s": 180.0})
    fresh, taken = Chain(scn, 1), Chain(scn, 1)
    fresh.activate(0, "automated", 1.0)
    taken.activate(0, "automated", 1.0, mean_speed_mps=9.0)
    assert fresh.slots[0]["mean_speed_mps"] == 1.0 and taken.slots[0]["mean_speed_mps"] == 9.0
    gap, lead = np.array([25.0]), np.array([1.0])
    for chain in (fresh, taken):
        chain.step(0.0, gap, lead, np.array([False]), np.array([30.0]))
    assert taken.slots[0]["v_cmd_mps"] > fresh.slots[0]["v_cmd_mps"] + 3.0


def radar_readings(sensor: dict, seed: int = 3, steps: int = 400) -> tuple[np.ndarray, ...]:
    """Sub-step by sub-step, the gap the automation read and the true gap."""
    ch = Chain(RingScenario(sensor=sensor), 1)
    ch.activate(0, "automated", 4.0, rng=np.random.default_rng(seed))
    gap, lead = np.array([8.0]), np.array([4.0])
    read, true = [], []
    for k in range(steps * ch.substeps):
        true.append(gap[0])
        ch.substep(k * ch.dt_s, gap, lead, start=k % ch.substeps == 0)
        read.append(ch.sensed_gap_m[0])
    return np.array(read), np.array(true)


def test_an_ideal_sensor_reads_the_truth_every_sub_step():
    read, true = radar_readings({})
    assert np.array_equal(read, true)


def test_a_radar_reads_every_cycle_with_its_errors():
    """A reading every 0.1 s (5 sub-steps), held between; range errors of the set
    standard deviation, independent between readings; one generator, one stream."""
    sensor = {"range_noise_m": 0.2, "range_rate_noise_mps": 0.1, "period_s": 0.1}
    read, true = radar_readings(sensor)
    cycles = read.reshape(-1, 5)
    assert (cycles == cycles[:, :1]).all()  # held within a cycle
    err = cycles[:, 0] - true.reshape(-1, 5)[:, 0]
    assert err.std() == pytest.approx(0.2, rel=0.15) and abs(err.mean()) < 0.05
    assert abs(np.corrcoef(err[1:], err[:-1])[0, 1]) < 0.2
    again, _ = radar_readings(sensor)
    other, _ = radar_readings(sensor, seed=4)
    assert np.array_equal(read, again) and not np.array_equal(read, other)


def test_a_noisy_sensor_needs_a_generator_and_a_whole_cycle():
    from hsc_cosim.scenario.load import validate_scenario
    from hsc_cosim.scenario.schema import ScenarioError

    ch = Chain(RingScenario(sensor={"range_noise_m": 0.1}), 1)
    with pytest.raises(ValueError, match="generator"):
        ch.activate(0, "automated", 4.0)
    with pytest.raises(ScenarioError, match=r"sensor\.period_s: must be a whole number of"):
        validate_scenario({"sensor": {"period_s": 0.05}})
