"""Metric definitions on hand-made signals with known answers."""

import numpy as np
import pandas as pd
import pytest

from hsc_cosim.metrics.ring import contact_events, jam_lifetimes, origin_crossings, rising_edges
from hsc_cosim.metrics.stern import braking_events, descents, events_at
from hsc_cosim.metrics.trajectory import ring_gaps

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


def test_the_ring_sensor_agrees_with_ring_gaps():
    """The session's compiled sensor (the ego is car 0) finds every car's leader and gap
    as the trajectory table's :func:`ring_gaps` does, from odometers past the loop."""
    from hsc_cosim.session.ring_road import EGO_ROW, sense_ring

    rng = np.random.default_rng(3)
    ring = rng.uniform(0, 100.0, (50, 6))
    lengths = rng.uniform(3, 6, 6)
    gap, leader = ring_gaps(ring, lengths, 100.0)
    ego = np.zeros(1, dtype=EGO_ROW)
    for row in range(50):
        for i in range(6):
            order = np.roll(np.arange(6), -i)  # car i is the sensor's car 0
            dist = np.full((1, 6), 250.0)  # every car drove 2.5 loops since its start
            g, j = sense_ring(
                0,
                0.0,
                dist,
                np.ones((1, 6)),
                np.zeros((1, 6)),
                0.1,
                ring[row, order],
                np.zeros(6),
                lengths[order],
                100.0,
                ego,
            )
            assert order[j] == leader[row, i]
            assert g == pytest.approx(gap[row, i]) and ego["gap_m"][0] == g


def test_metrics_of_a_hand_made_run_directory(tmp_path):
    """A run directory written by hand: every metric has a known answer."""
    from hsc_cosim.metrics.ring import compute_metrics
    from hsc_cosim.scenario.schema import RingScenario
    from hsc_cosim.storage.atomic import write_json, write_table
    from hsc_cosim.storage.rundir import manifest

    dt, loop = 0.1, 100.0
    t = np.round(np.arange(1, 2001) * dt, 1)  # 0.1 .. 200 s
    ids = ["ego", "b", "c"]
    speed = np.full((t.size, 3), 5.0)
    speed[t < 120.0, 1] = 0.0  # car b stands until 120 s: the jam's last standing instant 119.9
    ring = (np.array([0.0, 40.0, 70.0]) + np.cumsum(speed, axis=0) * dt) % loop
    accel = np.zeros_like(speed)
    for start in (60.0, 100.0, 130.0):  # car c brakes at 1 m/s² for 1 s: twice in the window
        accel[(t >= start) & (t < start + 1.0), 2] = -1.0
    rows = {
        "t_s": np.repeat(t, 3),
        "veh_id": np.tile(ids, t.size),
        "speed_mps": speed.ravel(),
        "accel_mps2": accel.ravel(),
        "ring_m": ring.ravel(),
        "gap_m": np.full(t.size * 3, 10.0),
    }
    write_table(pd.DataFrame(rows), tmp_path / "trajectories", "parquet")
    brake = np.zeros(t.size)
    for start in (50.0, 80.0, 90.0, 100.0, 140.0, 160.0):  # 4 presses in [75, 150)
        brake[(t >= start) & (t < start + 2.0)] = 0.3
    driver_brake = np.where(t >= 152.3, 0.4, 0.0)
    gap = np.full(t.size, 8.0)
    gap[(t > 155.0) & (t < 156.0)] = 1.5
    gap[t > 170.0] = 0.7  # after the 15 s window: not its minimum
    ego = pd.DataFrame(
        {
            "t_s": t,
            "speed_mps": speed[:, 0],
            "brake": brake,
            "accel_mps2": 0.0,
            "gap_m": gap,
            "driver_brake": driver_brake,
        }
    )
    write_table(ego, tmp_path / "ego", "parquet")
    info = {
        "scenario": RingScenario().model_dump(mode="json"),
        "vehicles": ids,
        "step_length_s": dt,
        "ring_length_m": loop,
        "teleports": 0,
        "failure_time_s": 150.0,
        "files": manifest(tmp_path, ["trajectories.parquet", "ego.parquet"]),
    }
    write_json(info, tmp_path / "run.json")
    m = compute_metrics(tmp_path)
    assert m["jam_lifetime_s"] == pytest.approx(119.9 - 75.0)
    assert m["jam_lifetime_first_free_s"] == pytest.approx(119.9 + 0.1 - 75.0)
    assert m["jam_dissipated"]
    assert m["braking_instances"] == 4
    # crossings of the origin up to the failure (150 s): ego 0 + 5*150 = 750 m -> 7,
    # b from 40 m driving 5 m/s from 120 s -> 190 m -> 1, c from 70 + 750 m -> 8
    assert m["throughput_veh_per_min"] == pytest.approx(16 / (150.0 / 60.0))
    assert m["failure_time_s"] == 150.0
    assert m["reaction_time_s"] == pytest.approx(2.3)
    assert m["min_gap_after_failure_m"] == pytest.approx(1.5)
    assert m["collision_after_failure"] is False
    assert m["collisions"] == 0
    # Stern et al.'s measures over the window [75, 150]
    win = (t >= 75.0) & (t <= 150.0)
    assert m["vehicle_km"] == pytest.approx(speed[win].sum() * dt / 1000.0)
    assert m["accel_std_mps2"] == pytest.approx(np.std(accel[win], axis=0).mean())
    assert m["speed_std_all_mps"] == pytest.approx(np.std(speed[win]))
    density = 3 / (loop / 1000.0)
    assert m["density_throughput_veh_per_h"] == pytest.approx(density * speed[win].mean() * 3.6)
    assert events_at(m, 0.5, 3) == pytest.approx((2 / 3, 2 / m["vehicle_km"]))
    assert events_at(m, 1.0, 3) == (0.0, 0.0)  # -1.0 is not below -1.0
    assert events_at(m, 0.01, 3) is None  # below the kept descents' floor: not counted


def test_sorted_ring_gaps_equal_the_pairwise_definition():
    """The n log n leader search gives the pairwise definition's leaders and gaps bit for bit,
    exact ties (cars at one place: a collision) included."""
    from hsc_cosim.metrics.trajectory import _ring_gaps_pairwise

    rng = np.random.default_rng(7)
    ring = rng.random((300, 21)) * 264.06
    ring[::5, 3] = ring[::5, 8]  # two cars at exactly the same place
    lengths = rng.uniform(4.0, 6.0, 21)
    fast, fast_leader = ring_gaps(ring, lengths, 264.06)
    slow, slow_leader = _ring_gaps_pairwise(ring, lengths, 264.06)
    np.testing.assert_array_equal(fast_leader, slow_leader)
    np.testing.assert_array_equal(fast, slow)


def test_descents_count_every_level_as_rising_edges_do():
    """Stern's braking events at any tau from the kept descents equal the rising edges of
    ``accel < -tau`` of every car (plateaus, a start below the level, one-step signals)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = np.round(rng.normal(0.0, 0.6, (rng.integers(1, 300), rng.integers(1, 5))), 1)
        pairs = descents(a)
        for tau in (0.05, 0.1, 0.3, 0.5, 0.55, 1.0, 2.0):
            want = sum(rising_edges(a[:, i] < -tau) for i in range(a.shape[1]))
            assert braking_events(pairs, tau) == want
    assert braking_events(descents(np.array([[-1.0], [-1.0], [0.0], [-1.0]])), 0.5) == 2
