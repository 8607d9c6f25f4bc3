"""Pedal mechanics: static balance, asymmetric feedback gains, stiffness never negative."""

import numpy as np
import pytest

from hsc_cosim.models.haptic_pedal import haptic_stiffness, pedal_force_n, pedal_step

K, B, M, TRAVEL = 100.0, 2.0, 0.05, 0.35


def settle(target_rad, intended_rad, foot_k, feedback=True, seconds=5.0, dt=0.02):
    angle = rate = 0.0
    for _ in range(round(seconds / dt)):
        k = haptic_stiffness(angle, target_rad, K) if feedback else K
        foot = K * intended_rad + foot_k * intended_rad  # feedforward + admittance
        angle, rate = pedal_step(angle, rate, k, B, M, foot, foot_k, 5.0, TRAVEL, dt)
    return angle, rate


def test_asymmetric_gains():
    assert haptic_stiffness(0.2, 0.1, K) == pytest.approx(K + 300 * 0.1)
    assert haptic_stiffness(0.1, 0.2, K) == pytest.approx(K - 30 * 0.1)
    assert haptic_stiffness(0.1, 0.1, K) == K


def test_stiffness_never_negative():
    for s in np.linspace(0, TRAVEL, 50):
        for t in np.linspace(0, TRAVEL, 50):
            assert haptic_stiffness(s, t, 2.0, kh_press=3000.0) >= 1.0


def test_passive_pedal_settles_at_intended_angle():
    angle, rate = settle(0.0, 0.2, foot_k=500.0, feedback=False)
    assert angle == pytest.approx(0.2, abs=1e-6)
    assert abs(rate) < 1e-6


def test_static_balance_with_feedback():
    target, intended, foot_k = 0.05, 0.25, 200.0
    angle, _ = settle(target, intended, foot_k)
    k_hc = haptic_stiffness(angle, target, K)
    foot = K * intended + foot_k * (intended - angle)
    assert pedal_force_n(k_hc, angle, 0.0, B) == pytest.approx(foot, rel=1e-6)
    assert target < angle < intended  # pushed back towards the target


def test_compliant_foot_follows_stiff_foot_overrules():
    target, intended = 0.05, 0.25
    compliant = settle(target, intended, foot_k=20.0)[0]
    stiff = settle(target, intended, foot_k=5000.0)[0]
    assert compliant < stiff
    assert stiff == pytest.approx(intended, abs=0.01)


def test_end_stops():
    assert settle(0.0, 2.0, foot_k=500.0, feedback=False)[0] == TRAVEL


def test_an_added_force_pushes_the_foot_back_to_its_balance():
    """A force feedback law's force at the foot plate: the pedal settles where the foot's
    force equals the spring's plus the added force."""
    intended, foot_k, push = 0.2, 300.0, 6.0
    angle = rate = 0.0
    for _ in range(500):
        foot = K * intended + foot_k * intended
        angle, rate = pedal_step(angle, rate, K, B, M, foot, foot_k, 5.0, TRAVEL, 0.02, push)
    assert angle == pytest.approx(intended - push / (K + foot_k))
    assert angle < intended and abs(rate) < 1e-6
