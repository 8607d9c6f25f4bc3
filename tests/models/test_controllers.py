"""The target-speed laws besides the FollowerStopper, their safety layer, and the chain's choice."""

import math

import numpy as np
import pytest

from hsc_cosim.models.chain import Chain
from hsc_cosim.models.controllers import mean_speed_update, pi_saturation_speed, safe_speed
from hsc_cosim.scenario.load import validate_scenario
from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.scenario.schema import RingScenario, ScenarioError


def test_mean_speed_lags_like_the_box_window():
    mean, dt, window = 0.0, 0.02, 60.0
    for _ in range(round(30.0 / dt)):  # a step to 10 m/s, watched for half the window
        mean = mean_speed_update(mean, 10.0, dt, window)
    assert mean == pytest.approx(10.0 * (1 - math.exp(-1.0)), rel=0.01)  # time constant 30 s
    assert mean_speed_update(3.0, 10.0, 1.0, 0.5) == 10.0  # a window shorter than the step


def test_pi_saturation_blends_target_and_leader():
    # far behind (gap >= gap_s + gamma): alpha 1, beta 1/2: half target, half previous
    v_target = 20.0 + 1.0 * (18.5 - 7.0) / 23.0
    assert pi_saturation_speed(18.5, 20.0, 20.0, 20.0, 16.0) == pytest.approx(
        0.5 * v_target + 0.5 * 16.0
    )
    # closer than gap_s = max(2 (v_lead - v), 4): alpha 0, beta 1: the leader's speed
    assert pi_saturation_speed(3.5, 20.0, 15.0, 20.0, 16.0) == pytest.approx(15.0)
    # a faster leader widens gap_s: 2 * 5 m/s = 10 m > 4 m
    assert pi_saturation_speed(9.0, 10.0, 15.0, 12.0, 11.0) == pytest.approx(15.0)
    assert pi_saturation_speed(3.0, 0.0, 0.0, 0.0, 0.0) == 0.0


@pytest.mark.parametrize("gap, lead", [(30.0, 0.0), (12.0, 8.0), (80.0, 25.0)])
def test_safe_speed_stops_behind_the_leader(gap, lead):
    b, reaction, min_gap = 3.0, 0.5, 2.0
    v = safe_speed(gap, lead, b, reaction, min_gap)
    assert v * reaction + v * v / (2 * b) == pytest.approx(gap - min_gap + lead * lead / (2 * b))
    assert safe_speed(1.5, 0.0, b, reaction, min_gap) == 0.0


def one_car(kind: str, **controller) -> Chain:
    scn = HighwayScenario(controller={"kind": kind, "u_mps": 30.0, **controller})
    chain = Chain(scn, 1)
    chain.activate(0, "automated", 20.0)
    return chain


@pytest.mark.parametrize(
    "kind, extra",
    [
        ("follower_stopper", {}),
        ("adaptive_follower_stopper", {}),
        ("headway_follower_stopper", {"headway_s": 1.2}),
        ("pi_saturation", {}),
    ],
)
def test_every_law_follows_a_steady_leader_without_contact(kind, extra):
    chain = one_car(kind, **extra)
    gap, lead = np.array([60.0]), np.array([20.0])
    gaps = []
    for k in range(3000):  # 300 s behind a leader at 20 m/s
        chain.step(k * 0.1, gap, lead)
        gap[0] += (20.0 - chain.speed_mps[0]) * 0.1
        gaps.append(gap[0])
    assert min(gaps) > 2.0
    assert chain.speed_mps[0] == pytest.approx(20.0, abs=1.0)  # it keeps up


def test_adaptive_u_holds_the_mean_speed_plus_its_margin():
    chain = one_car("adaptive_follower_stopper", window_s=20.0, u_margin_mps=1.0)
    gap, lead = np.array([500.0]), np.array([30.0])  # nothing near: U rules
    for k in range(600):
        chain.step(k * 0.1, gap, lead)
    # from 20 m/s the mean speed ratchets up by the margin: it never leaps to the limit
    assert 20.5 < chain.speed_mps[0] < 30.0
    assert chain.slots["v_cmd_mps"][0] <= chain.slots["mean_speed_mps"][0] + 1.0 + 1e-9


def test_the_safety_layer_caps_and_counts():
    scn = HighwayScenario(controller={"u_mps": 30.0, "safety_decel_mps2": 3.0})
    chain = Chain(scn, 1)
    chain.activate(0, "automated", 0.0)
    # standing 6 m behind a standing car: the FollowerStopper says U; the layer says no (the
    # gap shrinks a little over the step's sub-steps as the car starts)
    chain.step(0.0, np.array([6.0]), np.array([0.0]))
    cap = safe_speed(6.0, 0.0, 3.0, 0.5, 2.0)
    assert chain.slots["v_cmd_mps"][0] == pytest.approx(cap, rel=1e-3)
    assert chain.slots["v_cmd_mps"][0] <= cap
    assert chain.slots["safety_interventions"][0] == 1
    off = HighwayScenario(controller={"u_mps": 30.0, "safety_decel_mps2": 0.0})
    plain = Chain(off, 1)
    plain.activate(0, "automated", 0.0)
    plain.step(0.0, np.array([6.0]), np.array([0.0]))
    assert plain.slots["v_cmd_mps"][0] > 25.0  # near U: nothing caps it
    assert plain.slots["safety_interventions"][0] == 0


def test_controller_kind_is_validated():
    assert RingScenario().controller.kind == "follower_stopper"
    assert RingScenario().controller.safety_decel_mps2 == 0.0  # the paper's ring: as published
    assert HighwayScenario().controller.safety_decel_mps2 == 3.0
    with pytest.raises(ScenarioError, match="headway_follower_stopper"):
        validate_scenario({"controller": {"headway_s": 1.0}}, "test")
    with pytest.raises(ScenarioError, match="kind"):
        validate_scenario({"controller": {"kind": "pid"}}, "test")
