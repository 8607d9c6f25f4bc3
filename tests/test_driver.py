"""Synthetic driver, population and pedal sources: pure tests without SUMO."""

from dataclasses import replace

import numpy as np
import pytest

from hsc_cosim.config import DriverConfig, PedalConfig, PopulationConfig, Scenario, VehicleConfig
from hsc_cosim.cosim import EgoChain
from hsc_cosim.driver import PARAMETERS, SyntheticDriver, draw, idm_accel, participant
from hsc_cosim.pedal_sources import AutomatedPedals, DriverPedals, MonitoredAutomation, TracePedals
from hsc_cosim.powertrain import PowertrainState, pedals_for_accel, powertrain_step

DT = 0.02
QUIET = DriverConfig(speed_error_inv_ttc=0.0)


def quiet_params(k: int = 1, **change) -> object:
    """Participant ``k`` without estimation errors, pedal noise or attention drift."""
    p = participant(PopulationConfig(), k)
    return replace(p, gap_error_rel=0.0, pedal_noise_frac=0.0, attention_drift=0.0, **change)


def make_driver(params, seed: int = 0) -> SyntheticDriver:
    return SyntheticDriver(params, QUIET, VehicleConfig(), 7.0, DT, np.random.default_rng(seed))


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
    cfg = VehicleConfig()
    for v, a in [(3.0, 0.8), (5.0, 0.0), (5.0, -0.5), (5.0, -3.0), (1.0, -1.5)]:
        acc, brk = pedals_for_accel(cfg, v, a)
        st = PowertrainState(speed_mps=v)
        for _ in range(200):  # let the actuator lags settle at a frozen speed
            st = powertrain_step(cfg, PowertrainState(v, st.drive_force_n, st.brake_force_n), acc,
                                 brk, DT)
        assert st.accel_mps2 == pytest.approx(a, abs=1e-3)


def test_reaction_delay():
    """A leader that starts braking is acted upon one reaction time later."""
    params = quiet_params(anticipation=0.0)
    drv = make_driver(params)
    steps_before = round(params.reaction_time_s / DT)
    history = []
    for k in range(200):
        leader = 5.0 if k < 50 else 2.0  # the leader's speed drops at step 50
        drv.observe(20.0, 5.0, leader)
        history.append(drv.intended_accel())
    changed = next(k for k in range(51, 200) if history[k] != history[50])
    assert changed == 50 + steps_before


def stop_behind_standing_car(params, haptic: bool = False) -> tuple[float, float]:
    """Drive at 6 m/s towards a standing car 80 m ahead; return min gap and final speed."""
    scn = Scenario()
    drv = SyntheticDriver(params, scn.driver, scn.vehicle, 7.0, DT, np.random.default_rng(3))
    chain = EgoChain(scn, DriverPedals(drv, scn.pedals, haptic, 0.2), uses_controller=haptic)
    chain.state = PowertrainState(speed_mps=6.0)
    gap = min_gap = 80.0
    for k in range(600):
        v = chain.step(k * 0.1, gap, 0.0, False)
        gap -= v * 0.1
        min_gap = min(min_gap, gap)
    return min_gap, chain.speed_mps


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
    params = quiet_params(foot_stiffness_n_per_rad=foot_k)
    pedals = DriverPedals(make_driver(params), PedalConfig(), haptic, 0.2)
    for _ in range(500):
        acc, _ = pedals.actuate(0.6, 0.0, target, DT)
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
    pedals = DriverPedals(make_driver(quiet_params()), PedalConfig(), False, 0.2)
    for _ in range(50):
        pedals.actuate(0.5, 0.0, 0.0, DT)
    positions = [pedals.actuate(0.0, 0.4, 0.0, DT) for _ in range(60)]
    first_brake = next(i for i, (_, b) in enumerate(positions) if b > 0)
    assert first_brake * DT == pytest.approx(0.2, abs=DT + 1e-9)  # the transfer time
    assert all(a == 0.0 or b == 0.0 for a, b in positions)  # one foot, one pedal


def test_monitoring_driver_intervenes_after_takeover_time():
    params = quiet_params(takeover_time_s=2.0, alarm_ttc_s=4.0)
    drv = make_driver(params)
    src = MonitoredAutomation(AutomatedPedals(0.05), DriverPedals(drv, PedalConfig(), False, 0.2))
    gap, v, t = 20.0, 5.0, 0.0
    while src.driver_brake == 0.0 and t < 20.0:
        src.update(t, DT, 1.0, 0.0, gap, v, 2.0)  # closing at 3 m/s and speeding up
        v += 0.5 * DT
        gap -= (v - 2.0) * DT
        t += DT
    assert src.detected_s > 0.0
    assert src.intervene_s - src.detected_s == pytest.approx(2.0)
    assert src.intervened and src.driver_brake > 0.0
    assert t == pytest.approx(src.intervene_s + DT, abs=3 * DT)


def test_trace_pedals(tmp_path):
    f = tmp_path / "trace.csv"
    f.write_text("t_s,accelerator,brake\n0,0,0\n1,0.5,0\n2,0,0.2\n")
    src = TracePedals.from_csv(f)
    assert src.update(0.5) == pytest.approx((0.25, 0.0))
    assert src.update(5.0) == pytest.approx((0.0, 0.2))
    for text, needle in [
        ("t_s,accelerator\n0,0\n", "lacks column"),
        ("t_s,accelerator,brake\n0,0,0\n0,0,0\n", "increase"),
        ("t_s,accelerator,brake\n0,2,0\n", "[0, 1]"),
        ("t_s,accelerator,brake\n0,x,0\n", "non-numeric"),
    ]:
        f.write_text(text)
        with pytest.raises(ValueError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            TracePedals.from_csv(f)


def test_driver_learns_from_a_pedal_that_pushes_back():
    drv = make_driver(quiet_params(cue_learning_rate_per_s=1.0))
    v0 = drv.desired_speed_mps
    jnd = QUIET.stiffness_jnd
    drv.feel_stiffness(jnd * 0.9, 10.0)  # not noticed
    assert drv.desired_speed_mps == v0
    drv.feel_stiffness(jnd + 0.1, 1.0)
    assert drv.desired_speed_mps == pytest.approx(v0 * np.exp(-0.1))
    for _ in range(1000):
        drv.feel_stiffness(jnd + 1.0, 1.0)
    assert drv.desired_speed_mps == pytest.approx(QUIET.min_desired_speed_factor * 7.0)


def test_haptic_feedback_lowers_desired_speed_only_in_haptic():
    for haptic in (False, True):
        drv = make_driver(quiet_params(cue_learning_rate_per_s=1.0))
        v0 = drv.desired_speed_mps
        pedals = DriverPedals(drv, PedalConfig(), haptic, 0.2)
        for _ in range(200):  # 0.6 pressed while the controller wants it released
            pedals.update(0.0, DT, 0.0, 0.0, 30.0, 5.0, 5.0)
        assert (drv.desired_speed_mps < v0) is haptic
