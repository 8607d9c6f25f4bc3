"""Synthetic driver, population and pedal inputs: pure tests without SUMO.

The driver's functions act on a slot of a one-car :class:`Chain`, as in a session.
"""

from dataclasses import replace

import numpy as np
import pytest

from hsc_cosim.models import driver as drv
from hsc_cosim.models.chain import Chain, SingleCar
from hsc_cosim.models.driver import PARAMETERS, draw, idm_accel, participant
from hsc_cosim.models.pedal_sources import TracePedals
from hsc_cosim.models.powertrain import car_of, pedals_for_accel, powertrain_step
from hsc_cosim.scenario.schema import DriverConfig, PopulationConfig, RingScenario, VehicleConfig

DT = 0.02
QUIET = RingScenario(driver=DriverConfig(speed_error_inv_ttc=0.0))
CAR = car_of(VehicleConfig())


def quiet_params(k: int = 1, **change) -> object:
    """Participant ``k`` without estimation errors, pedal noise or attention drift."""
    p = participant(PopulationConfig(), k)
    return replace(p, gap_error_rel=0.0, pedal_noise_frac=0.0, attention_drift=0.0, **change)


class Driver:
    """One participant seated in a one-slot chain, with the driver's functions at hand."""

    def __init__(self, params, kind="driver", haptic=False, seed=0, scn=QUIET, speed=0.0):
        self.ch = Chain(scn, 1)
        self.ch.activate(
            0,
            kind,
            speed,
            haptic,
            kind != "driver" or haptic,
            params,
            np.random.default_rng(seed),
            7.0,
        )
        ch = self.ch
        self.s, self.c = ch.slots[0], ch.c
        self.state = (self.s, ch.delay[0], ch.noise[0], ch.used[0], ch.blocks[0])

    def observe(self, gap, v, vl):
        drv.observe(*self.state, gap, v, vl, self.c)

    def intended_accel(self):
        s, buf, noise, _, _ = self.state
        return drv.intended_accel(s, buf, noise, self.c)

    def actuate(self, acc_int, brk_int, target):
        drv.actuate(self.s, acc_int, brk_int, target, self.c)
        return float(self.s["accelerator"]), float(self.s["brake"])

    def feel_stiffness(self, rel):
        drv.feel_stiffness(self.s, rel, self.c)

    @property
    def desired_speed_mps(self):
        return float(self.s["desired_speed_mps"])


def test_population_is_reproducible_and_bounded():
    pop = PopulationConfig()
    assert participant(pop, 5) == participant(pop, 5)
    assert participant(pop, 5) != participant(pop, 6)
    assert participant(pop, 5) != participant(pop, 5, seed=2)
    for k in range(1, 40):
        p = participant(pop, k)
        for name in PARAMETERS:
            d = getattr(pop, name)
            assert d.lo <= getattr(p, name) <= d.hi
    # a parameter's draws do not depend on the others' distributions
    wider = pop.model_copy(update={"time_headway_s": pop.reaction_time_s})
    assert participant(wider, 3).reaction_time_s == participant(pop, 3).reaction_time_s
    with pytest.raises(ValueError):
        participant(pop, 0)


def test_population_matches_its_distribution():
    d = PopulationConfig().reaction_time_s
    x = np.array([draw(d, 7, "reaction_time_s", k) for k in range(1, 400)])
    assert np.median(x) == pytest.approx(d.center, rel=0.08)


def test_idm_free_road_and_equilibrium():
    assert idm_accel(1e6, 0.0, 0.0, 7.0, 1.5, 2.0, 1.0, 1.5) == pytest.approx(1.0)
    # at the equilibrium gap s_e = s* / sqrt(1 - (v/v0)^4) the acceleration vanishes
    v = 4.0
    s_e = (2.0 + v * 1.5) / np.sqrt(1 - (v / 7.0) ** 4)
    assert idm_accel(s_e, v, v, 7.0, 1.5, 2.0, 1.0, 1.5) == pytest.approx(0.0, abs=1e-12)


def test_internal_model_inverts_the_powertrain():
    for v, a in [(3.0, 0.8), (5.0, 0.0), (5.0, -0.5), (5.0, -3.0), (1.0, -1.5)]:
        acc, brk = pedals_for_accel(CAR, v, a)
        drive = brake = 0.0
        for _ in range(200):  # let the actuator lags settle at a frozen speed
            _, drive, brake, accel = powertrain_step(CAR, v, drive, brake, acc, brk, DT)
        assert accel == pytest.approx(a, abs=1e-3)


def test_reaction_delay():
    """A leader that starts braking is acted upon one reaction time later."""
    params = quiet_params(anticipation=0.0)
    d = Driver(params)
    steps_before = round(params.reaction_time_s / DT)
    history = []
    for k in range(200):
        leader = 5.0 if k < 50 else 2.0  # the leader's speed drops at step 50
        d.observe(20.0, 5.0, leader)
        history.append(d.intended_accel())
    changed = next(k for k in range(51, 200) if history[k] != history[50])
    assert changed == 50 + steps_before


def stop_behind_standing_car(
    params,
    haptic: bool = False,
    scn: RingScenario | None = None,
    leader_mps: float = 0.0,
    ttc_log: list | None = None,
) -> tuple[float, float]:
    """Drive at 6 m/s towards a car 80 m ahead; return min gap and final speed.

    ``ttc_log`` collects ``(time to collision, brake)`` at every step.
    """
    car = SingleCar(Driver(params, haptic=haptic, seed=3, scn=scn or RingScenario(), speed=6.0).ch)
    gap = min_gap = 80.0
    for k in range(600):
        v = car.step(k * 0.1, gap, leader_mps, False)
        if ttc_log is not None:
            closing = v - leader_mps
            ttc_log.append((gap / closing if closing > 0 else np.inf, float(car.s["brake"])))
        gap -= (v - leader_mps) * 0.1
        min_gap = min(min_gap, gap)
    return min_gap, car.speed_mps


def leader_brakes(scn: RingScenario) -> list[tuple[float, float, float]]:
    """Following at 6 m/s, 14 m behind, the leader brakes at 2 m/s² to 1 m/s (a wave's
    tail). Returns ``(time to collision, brake, gap)`` every 0.1 s."""
    params = quiet_params(alarm_ttc_s=4.0, anticipation=0.0)
    car = SingleCar(Driver(params, seed=3, scn=scn, speed=6.0).ch)
    gap, lead, log = 14.0, 6.0, []
    for k in range(300):
        if k >= 50:
            lead = max(lead - 0.2, 1.0)
        v = car.step(0.1 * k, gap, lead, False)
        closing = v - lead
        log.append((gap / closing if closing > 0 else np.inf, float(car.s["brake"]), gap))
        gap -= closing * 0.1
    return log


def test_a_looming_leader_is_answered_with_the_brake_pedal():
    """Closing in on a braking leader, the driver presses the brake once the TTC is short,
    harder than the same driver without looming braking, who leaves most to the engine
    (a car coasting in a low gear: the open roads' 900 N of engine braking)."""
    low_gear = VehicleConfig()
    on = leader_brakes(RingScenario(driver=DriverConfig(speed_error_inv_ttc=0.0), vehicle=low_gear))
    no_looming = DriverConfig(speed_error_inv_ttc=0.0, looming_braking=False)
    off = leader_brakes(RingScenario(driver=no_looming, vehicle=low_gear))

    def first_press(log: list) -> int:
        return next(k for k, (_, brake, _) in enumerate(log) if brake > 0.05)

    assert on[first_press(on)][0] < 4.0 + 1.0  # at a short time to collision (plus the delay)
    assert first_press(on) <= first_press(off)
    assert max(b for _, b, _ in on) > 2.0 * max(b for _, b, _ in off)
    assert min(g for *_, g in on) > 0.5  # no contact


def slow_down_on_a_free_road(haptic: bool, **driver: bool) -> tuple[float, float]:
    """At 6 m/s, 100 m behind a leader as fast, a driver who wants 3.5 m/s: the largest
    brake press and the speed 20 s later."""
    scn = RingScenario(driver=DriverConfig(speed_error_inv_ttc=0.0, **driver))
    params = quiet_params(desired_speed_factor=0.5)
    car = SingleCar(Driver(params, haptic=haptic, seed=3, scn=scn, speed=6.0).ch)
    brake = 0.0
    for k in range(200):
        car.step(0.1 * k, 100.0, 6.0, False)
        brake = max(brake, float(car.s["brake"]))
    return brake, car.speed_mps


def test_a_haptic_driver_whose_foot_stays_slows_down_on_the_engine():
    """With ``haptic_foot_stays`` a haptic driver slows down for their own reasons by
    releasing the accelerator (the engine brakes) and keeps the foot off the brake; a
    manual driver, or a haptic one without the key, presses the brake."""
    for haptic, stays in ((False, True), (True, False), (True, True)):
        brake, v = slow_down_on_a_free_road(
            haptic, haptic_foot_stays=stays, brake_for_leader_only=False
        )
        assert v < 5.0  # slowed down either way
        assert (brake == 0.0) is (haptic and stays), (haptic, stays, brake)


def test_a_driver_who_brakes_for_the_leader_only_slows_to_their_speed_on_the_engine():
    """With ``brake_for_leader_only`` any driver slows to their own desired speed on the
    engine (nothing ahead demands the brake), and still brakes for a braking leader."""
    for haptic in (False, True):
        for only in (False, True):
            brake, v = slow_down_on_a_free_road(haptic, brake_for_leader_only=only)
            assert v < 5.0
            assert (brake == 0.0) is only, (haptic, only, brake)
    scn = RingScenario(driver=DriverConfig(speed_error_inv_ttc=0.0, brake_for_leader_only=True))
    log = leader_brakes(scn)
    assert max(b for _, b, _ in log) > 0.1 and min(g for *_, g in log) > 0.5


def test_a_haptic_driver_whose_foot_stays_still_brakes_for_a_standing_car():
    scn = RingScenario(driver=DriverConfig(haptic_foot_stays=True))
    log: list = []
    min_gap, v_end = stop_behind_standing_car(
        participant(PopulationConfig(), 1), haptic=True, scn=scn, ttc_log=log
    )
    assert v_end < 1e-3 and min_gap > 0.3  # it stands (the engine braking fades as v does)
    assert max(b for _, b in log) > 0.1  # the looming leader is braked for with the pedal


def test_a_haptic_force_is_felt_within_the_haptic_reaction_time():
    """The felt stiffening follows a step through a lag of ``haptic_reaction_s`` (0.3 s)."""
    d = Driver(quiet_params(haptic_reaction_s=0.3))
    felt = []
    for _ in range(50):  # 1 s of a pedal 100 % stiffer than passive
        d.feel_stiffness(1.0)
        felt.append(float(d.s["haptic_cue"]))
    at = next(k for k, x in enumerate(felt) if x >= 1 - np.exp(-1)) * DT
    assert at == pytest.approx(0.3, abs=2 * DT)
    assert at < participant(PopulationConfig(), 1).reaction_time_s  # faster than a visual cue


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_manual_driver_stops_behind_standing_car(k):
    min_gap, v_end = stop_behind_standing_car(participant(PopulationConfig(), k))
    assert v_end == 0.0
    assert 0.3 < min_gap < 6.0


def test_haptic_driver_stops_behind_standing_car():
    min_gap, v_end = stop_behind_standing_car(participant(PopulationConfig(), 1), haptic=True)
    assert v_end == 0.0 and min_gap > 0.3


def settle_driver_pedal(haptic: bool, foot_k: float, target: float) -> float:
    """Accelerator fraction a driver's foot settles at for a constant intention."""
    d = Driver(quiet_params(foot_stiffness_n_per_rad=foot_k), haptic=haptic)
    for _ in range(500):
        acc, _ = d.actuate(0.6, 0.0, target)
    return acc


def test_haptic_pedal_pushes_back_and_foot_decides():
    manual = settle_driver_pedal(False, 150.0, 0.0)
    assert manual == pytest.approx(0.6, abs=1e-6)
    release = settle_driver_pedal(True, 150.0, 0.0)
    press = settle_driver_pedal(True, 150.0, 1.0)
    assert release < manual < press  # stiffer above the target, softer below
    assert (manual - release) > 5 * (press - manual)  # K_h 300 vs 30
    compliant = settle_driver_pedal(True, 30.0, 0.0)
    stiff = settle_driver_pedal(True, 1000.0, 0.0)
    assert compliant < release < stiff < manual


def test_foot_moves_between_pedals():
    d = Driver(quiet_params())
    for _ in range(50):
        d.actuate(0.5, 0.0, 0.0)
    positions = [d.actuate(0.0, 0.4, 0.0) for _ in range(60)]
    first_brake = next(i for i, (_, b) in enumerate(positions) if b > 0)
    assert first_brake * DT == pytest.approx(0.2, abs=DT + 1e-9)  # the transfer time
    assert all(a == 0.0 or b == 0.0 for a, b in positions)  # one foot, one pedal


def test_monitoring_driver_intervenes_after_takeover_time():
    params = quiet_params(takeover_time_s=2.0, alarm_ttc_s=4.0)
    d = Driver(params, kind="supervised", speed=5.0)
    car, s = SingleCar(d.ch), d.s
    gap, t = 20.0, 0.0
    while s["driver_brake"] == 0.0 and t < 20.0:
        car.step(t, gap, 2.0, True)  # the failed automation closes in and speeds up
        gap -= (car.speed_mps - 2.0) * 0.1
        t += 0.1
    assert s["detected_s"] > 0.0
    assert s["intervene_s"] - s["detected_s"] == pytest.approx(2.0)
    assert s["intervened"] and s["driver_brake"] > 0.0
    assert t == pytest.approx(s["intervene_s"] + 0.1, abs=0.1 + 3 * DT)


def test_trace_pedals(tmp_path):
    f = tmp_path / "trace.csv"
    f.write_text("t_s,accelerator,brake\n0,0,0\n1,0.5,0\n2,0,0.2\n")
    src = TracePedals.from_csv(f)
    assert src.read(0.5) == pytest.approx((0.25, 0.0))
    assert src.read(5.0) == pytest.approx((0.0, 0.2))
    for text, needle in [
        ("t_s,accelerator\n0,0\n", "lacks column"),
        ("t_s,accelerator,brake\n0,0,0\n0,0,0\n", "increase"),
        ("t_s,accelerator,brake\n0,2,0\n1,0,0\n", "[0, 1]"),
        ("t_s,accelerator,brake\n0,0,0\n", "two or more rows"),
        ("t_s,accelerator,brake\n0,x,0\n", "non-numeric"),
    ]:
        f.write_text(text)
        with pytest.raises(ValueError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            TracePedals.from_csv(f)


def test_driver_learns_from_a_pedal_that_pushes_back():
    d = Driver(quiet_params(cue_learning_rate_per_s=1.0, haptic_reaction_s=DT))  # felt at once
    v0 = d.desired_speed_mps
    jnd = QUIET.driver.stiffness_jnd
    d.feel_stiffness(jnd * 0.9)  # not noticed
    assert d.desired_speed_mps == v0
    for _ in range(50):  # 1 s
        d.feel_stiffness(jnd + 0.1)
    assert d.desired_speed_mps == pytest.approx(v0 * np.exp(-0.1))
    for _ in range(50_000):
        d.feel_stiffness(jnd + 1.0)
    assert d.desired_speed_mps == pytest.approx(QUIET.driver.min_desired_speed_factor * 7.0)


def test_a_learned_slowdown_fades_without_pushback_at_the_recovery_rate():
    """Without a noticed stiffening the desired speed returns to the driver's own at
    ``cue_recovery_rate_per_s``; at 0 (the model before) the slowdown stays."""
    for rate in (0.0, 0.05):
        scn = RingScenario(
            driver=DriverConfig(speed_error_inv_ttc=0.0, cue_recovery_rate_per_s=rate)
        )
        d = Driver(quiet_params(cue_learning_rate_per_s=1.0, haptic_reaction_s=DT), scn=scn)
        own = d.desired_speed_mps
        for _ in range(50_000):
            d.feel_stiffness(QUIET.driver.stiffness_jnd + 1.0)
        low = d.desired_speed_mps
        assert low == pytest.approx(QUIET.driver.min_desired_speed_factor * 7.0)
        for _ in range(round(20.0 / DT)):  # 20 s without pushback
            d.feel_stiffness(0.0)
        expected = own - (own - low) * np.exp(-rate * 20.0)
        assert d.desired_speed_mps == pytest.approx(expected, rel=1e-6)
        assert (d.desired_speed_mps > low) is (rate > 0.0)


def test_haptic_feedback_lowers_desired_speed_only_in_haptic():
    """Settled at 5 m/s, the driver meets a standing car 15 m ahead: the controller wants the
    pedal released at once, the driver's foot follows a reaction time later. The car's
    engine braking is pinned: it sets how far the settled pedal stands above the released
    target, so how strong the cue is."""
    sensitive = RingScenario(
        driver=DriverConfig(speed_error_inv_ttc=0.0, stiffness_jnd=0.1),
        vehicle=VehicleConfig(engine_brake_force_n=350.0),
    )
    for haptic in (False, True):
        d = Driver(
            quiet_params(cue_learning_rate_per_s=1.0), haptic=haptic, speed=5.0, scn=sensitive
        )
        car = SingleCar(d.ch)
        for k in range(20):
            car.step(0.1 * k, 30.0, 5.0, False)
        v0, gap = d.desired_speed_mps, 15.0
        for k in range(40):
            gap -= car.step(2.0 + 0.1 * k, gap, 0.0, False) * 0.1
        assert (d.desired_speed_mps < v0) is haptic


def test_a_pushing_pedal_moves_the_foot_within_a_tenth_of_a_second():
    """The reflexive (admittance) answer to a stiffening is mechanical and fast: within 0.1 s
    the foot is pushed back 90 % of its final way, a compliant foot much further than a
    stiff one (Abbink et al. 2011: the neuromuscular admittance decides)."""
    moved = {}
    for foot_k in (40.0, 600.0):
        d = Driver(quiet_params(foot_stiffness_n_per_rad=foot_k), haptic=True)
        for _ in range(300):
            start, _ = d.actuate(0.6, 0.0, 0.6)  # the pedal at its target: passive
        path = [d.actuate(0.6, 0.0, 0.0)[0] for _ in range(300)]  # the target drops to 0
        moved[foot_k] = start - path[-1]
        assert start - path[4] > 0.9 * moved[foot_k] > 0.0  # 5 sub-steps: 0.1 s
    assert moved[40.0] > 2.0 * moved[600.0]


def held_accelerations(threshold: float, steps: int = 3000) -> tuple[np.ndarray, int]:
    """A participant following a leader whose speed swings (4 +- 1 m/s, 20 s period):
    the acceleration they act on, sub-step by sub-step, and the sub-steps that loomed."""
    d = Driver(quiet_params(action_threshold_mps2=threshold), speed=4.0)
    gap, v, held, urgent = 12.0, 4.0, [], 0
    for k in range(steps):
        vl = 4.0 + np.sin(2 * np.pi * k * DT / 20.0)
        d.observe(gap, v, vl)
        s, buf, noise, used, block = d.state
        drv.intended_pedals(s, buf, noise, used, block, CAR, d.c)
        held.append(float(s["held_accel_mps2"]))
        urgent += bool(drv.looming(gap, v, vl, float(s["alarm_ttc_s"])))
        v = max(v + held[-1] * DT, 0.0)
        gap += (vl - v) * DT
    return np.array(held), urgent


def test_drivers_hold_their_acceleration_between_action_points():
    """Threshold 0: the acted-on acceleration follows the wish every sub-step; above 0
    it is piecewise constant and every jump is larger than the threshold."""
    continuous, _ = held_accelerations(0.0)
    held, urgent = held_accelerations(0.3)
    assert np.count_nonzero(np.diff(continuous)) > 0.9 * (continuous.size - 1)
    jumps = np.abs(np.diff(held))[np.diff(held) != 0]
    assert urgent == 0 and 3 <= jumps.size < 0.05 * held.size
    assert (jumps > 0.3).all()
