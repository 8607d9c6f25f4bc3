"""Metric definitions on hand-made signals with known answers."""

import numpy as np
import pytest

from analysis.metrics import contact_events, jam_lifetimes, origin_crossings, rising_edges
from hsc_cosim.trajectory import ring_gaps

T = np.round(np.arange(0.0, 480.05, 0.1), 1)


def test_jam_that_ends_at_a_known_time():
    standing = T < 200.0
    sustained, paper = jam_lifetimes(T, standing, 75.0, 480.0, 30.0)
    assert paper == pytest.approx(125.0)
    assert sustained == pytest.approx(199.9 - 75.0)


def test_jam_with_a_gap_in_standing_then_persisting():
    standing = (T < 100.0) | (T > 120.0)  # nobody stands for 20 s, then the wave returns
    sustained, paper = jam_lifetimes(T, standing, 75.0, 480.0, 30.0)
    assert paper == pytest.approx(25.0)  # the paper's first-instant definition
    assert sustained == 405.0


def test_never_and_no_jam():
    assert jam_lifetimes(T, np.ones_like(T, bool), 75.0, 480.0, 30.0) == (405.0, 405.0)
    assert jam_lifetimes(T, np.zeros_like(T, bool), 75.0, 480.0, 30.0) == (0.0, 0.0)


def test_braking_instances_count_presses():
    brake = np.zeros(100)
    brake[10:20] = 0.3
    brake[40:41] = 0.5
    brake[60:90] = 0.2
    assert rising_edges(brake > 0.05) == 3
    assert rising_edges(np.ones(5, bool)) == 1


def test_origin_crossings_and_collisions():
    loop = 100.0
    ring = np.stack([(np.arange(0, 350, 1.0) + off) % loop for off in (0.0, 50.0)], axis=1)
    assert origin_crossings(ring, loop) == 3 + 3  # driven 0..349 and 50..399
    gap = np.array([[1.0, 2.0], [0.0, 2.0], [-0.5, 2.0], [1.0, 0.0], [0.0, 1.0]])
    assert contact_events(gap) == 3


def test_ring_gaps_bumper_to_bumper_and_overlap():
    ring = np.array([[10.0, 20.0, 90.0]])
    gap, leader = ring_gaps(ring, np.array([5.0, 4.0, 3.0]), 100.0)
    assert leader.tolist() == [[1, 2, 0]]
    np.testing.assert_allclose(gap, [[6.0, 67.0, 15.0]])
    gap, _ = ring_gaps(np.array([[10.0, 12.0]]), np.array([5.0, 5.0]), 100.0)
    assert gap[0, 0] == pytest.approx(-3.0)  # overlapping: a collision


def test_leader_of_agrees_with_ring_gaps():
    from hsc_cosim.trajectory import leader_of

    rng = np.random.default_rng(3)
    ring = rng.uniform(0, 100.0, (50, 6))
    lengths = rng.uniform(3, 6, 6)
    gap, leader = ring_gaps(ring, lengths, 100.0)
    for row in range(50):
        for i in range(6):
            g, j = leader_of(ring[row], lengths, 100.0, i)
            assert j == leader[row, i]
            assert g == pytest.approx(gap[row, i])
