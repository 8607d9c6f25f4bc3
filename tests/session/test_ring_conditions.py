"""The three conditions and the silent failure with real SUMO."""

import numpy as np
import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.scenario.schema import Dist
from hsc_cosim.session.ring import run_session
from hsc_cosim.storage.rundir import read_table
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo


def short(scn, duration_s=150.0, **population):
    """A session whose failure happens at its nominal end, ``duration_s``."""
    pop = scn.population.model_copy(update=population)
    return scn.model_copy(
        update={
            "duration_s": duration_s,
            "failure": scn.failure.model_copy(update={"time_s": duration_s}),
            "population": pop,
        }
    )


def fixed(value: float) -> Dist:
    return Dist(kind="lognormal", center=value, spread=0.0, lo=value, hi=value)


def test_manual_has_no_failure_and_no_controller(ring_scenario, tmp_path):
    r = run_session(short(ring_scenario), "manual", tmp_path / "m")
    ego = read_table(r.out_dir, "ego")
    assert r.run_info["end_time_s"] == pytest.approx(150.0)
    assert ego["v_cmd_mps"].isna().all() and not ego["failure"].any()
    assert r.metrics["failure_time_s"] is None and r.metrics["reaction_time_s"] is None
    assert ego["accelerator"].max() > 0.1 and ego["brake"].max() > 0.0  # the driver drives


def test_haptic_failure(ring_scenario, tmp_path):
    r = run_session(short(ring_scenario), "haptic", tmp_path / "h")
    ego = read_table(r.out_dir, "ego")
    after = ego[ego["failure"]]
    f = ring_scenario.failure
    assert after["t_s"].iloc[0] == pytest.approx(150.0)
    assert (after["sensed_gap_m"] == 1000.0).all()
    assert (after["v_cmd_mps"] == ring_scenario.controller.u_mps).all()
    assert r.run_info["end_time_s"] <= 150.0 + f.max_after_s + 1e-6
    assert r.run_info["end_time_s"] >= 150.0 + f.observe_s - 1e-6
    m = r.metrics
    assert m["failure_time_s"] == 150.0
    assert m["min_gap_after_failure_m"] > 0.0 and not m["collision_after_failure"]
    # the pedal is stiffer than passive only where it stands above the controller's target
    # (rows where the pedal moves fast are left out: eq. 4 acts on the sub-step's start)
    steady = ego["accelerator"].diff().abs() < 0.01
    e = ego[steady]
    k = e["accelerator_stiffness_n_per_rad"]
    k0 = ring_scenario.pedals.accelerator_stiffness_n_per_rad
    above = e["accelerator"] > e["accelerator_target"] + 0.01
    below = e["accelerator"] < e["accelerator_target"] - 0.01
    assert (k[above] >= k0 - 1e-9).all() and (k[below] <= k0 + 1e-9).all()
    assert (k > k0).any() and (k < k0).any() and steady.mean() > 0.8


@pytest.mark.parametrize(("takeover_s", "crash"), [(0.8, False), (5.0, True)])
def test_automated_failure_late_takeover_collides(ring_scenario, tmp_path, takeover_s, crash):
    scn = short(ring_scenario, takeover_time_s=fixed(takeover_s), attention_drift=fixed(0.05))
    r = run_session(scn, "automated", tmp_path / f"a{takeover_s}")
    m = r.metrics
    assert m["collision_after_failure"] is crash
    assert (r.run_info["ended_by"] == "collision") is crash
    if not crash:
        assert m["reaction_time_s"] == pytest.approx(takeover_s + 0.5, abs=1.5)
        assert m["min_gap_after_failure_m"] > 0.0
        assert r.run_info["ended_by"] == "takeover"
    ego = read_table(r.out_dir, "ego")
    before = ego[~ego["failure"] & ego["driver_brake"].notna()]
    assert (before["driver_brake"] == 0.0).all()  # feet off the pedals until the failure


def test_same_participant_same_session(ring_scenario, tmp_path):
    scn = short(ring_scenario, duration_s=60.0)
    a = run_session(scn.model_copy(update={"participant": 3}), "haptic", tmp_path / "a")
    b = run_session(scn.model_copy(update={"participant": 3}), "haptic", tmp_path / "b")
    c = run_session(scn.model_copy(update={"participant": 4}), "haptic", tmp_path / "c")
    ea, eb, ec = (read_table(r.out_dir, "ego") for r in (a, b, c))
    pd.testing.assert_frame_equal(ea, eb)
    assert not np.allclose(ea["speed_mps"], ec["speed_mps"][: len(ea)])


def test_paper_ordering_over_participants(ring_scenario, tmp_path):
    """Three participants through all conditions reproduce the paper's orderings.

    Participants 3-5 of population seed 1: two of them keep the jam in manual.
    """
    per = {c: [] for c in ("manual", "haptic", "automated")}
    for k in (3, 4, 5):
        scn = ring_scenario.model_copy(update={"participant": k})
        for c in per:
            per[c].append(run_session(scn, c, tmp_path / f"{k}-{c}").metrics)

    def mean(c, key):
        return float(np.mean([m[key] for m in per[c]]))

    for key in ("platoon_speed_std_mps", "ego_speed_std_mps", "jam_lifetime_s"):
        assert mean("automated", key) < mean("haptic", key) < mean("manual", key), key
    assert mean("haptic", "braking_instances") < mean("manual", "braking_instances")
    assert mean("automated", "braking_instances") < mean("manual", "braking_instances")
    assert mean("automated", "throughput_veh_per_min") > mean("manual", "throughput_veh_per_min")
    assert mean("haptic", "min_gap_after_failure_m") > mean("automated", "min_gap_after_failure_m")
    assert not any(m["collision_after_failure"] for m in per["haptic"])
    assert all(m["teleports"] == 0 for ms in per.values() for m in ms)


def test_cli_participant_and_trace(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    trace.write_text("t_s,accelerator,brake\n0,0.22,0\n20,0.22,0\n21,0,0.5\n40,0,0.5\n")
    out = tmp_path / "trace-run"
    args = ["run", str(RING_YAML), "--condition", "manual", "--duration", "40", "--out", str(out)]
    assert main([*args, "--pedal-trace", str(trace)]) == 0
    ego = read_table(out, "ego")
    assert ego.loc[ego["t_s"] > 30, "speed_mps"].max() == 0.0  # the trace's brake held
    run = (out / "run.json").read_text()
    assert "TracePedals" in run
    capsys.readouterr()
    trace.write_text("t_s,accel\n0,0\n")
    assert main([*args, "--pedal-trace", str(trace)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lacks column" in err[0]
    assert main([*args, "--participant", "0"]) == 2
    assert main([*args[:2], "--condition", "idm", "--pedal-trace", str(trace)]) == 2
    assert main([*args, "--population-seed", "5", "--participant", "2", "--force"]) == 0


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_streaming_output_equals_in_memory(ring_scenario, tmp_path, fmt):
    scn = short(ring_scenario, duration_s=60.0)
    runs = {}
    for chunk in (0, 170):
        s = scn.model_copy(update={"output": scn.output.model_copy(update={"chunk_steps": chunk})})
        runs[chunk] = run_session(s, "haptic", tmp_path / f"{fmt}-{chunk}", fmt=fmt)
    whole, chunked = (read_table(runs[c].out_dir, "trajectories") for c in (0, 170))
    pd.testing.assert_frame_equal(whole, chunked)
    steps = runs[170].run_info["steps"]
    assert len(whole) == steps * 21
    if fmt == "parquet":
        import pyarrow.parquet as pq

        groups = pq.ParquetFile(runs[170].out_dir / "trajectories.parquet").metadata.num_row_groups
        assert groups == -(-steps // 170)  # row groups of 170 steps
    assert not list(runs[170].out_dir.glob(".*.tmp"))


def test_stern_braking_events_from_every_car_and_no_pedal_count_for_idm(ring_scenario, tmp_path):
    """The idm ego has no pedals: no brake-press count, and a warning says so. Stern et
    al.'s braking events of every car, at the tau of the idm session, are the rising edges
    of ``accel < -tau`` in the trajectory file; one automated car cuts them by far."""
    from hsc_cosim.metrics.ring import rising_edges
    from hsc_cosim.metrics.stern import events_at

    scn = ring_scenario.model_copy(
        update={
            "duration_s": 200.0,
            "failure": ring_scenario.failure.model_copy(update={"enabled": False}),
        }
    )
    idm = run_session(scn, "idm", tmp_path / "idm")
    auto = run_session(scn, "automated", tmp_path / "a")
    assert idm.metrics["braking_instances"] is None
    assert any("no pedals" in w for w in idm.metrics["warnings"])
    assert auto.metrics["braking_instances"] is not None
    tau = idm.metrics["accel_std_mps2"]
    assert 0.2 < tau < 1.0
    for r in (idm, auto):
        traj = read_table(r.out_dir, "trajectories")
        win = traj[traj["t_s"] >= scn.metrics.transient_s]
        accel = win["accel_mps2"].to_numpy(float).reshape(-1, 21)
        want = sum(rising_edges(accel[:, i] < -tau) for i in range(21))
        per_vehicle, kappa = events_at(r.metrics, tau, 21)
        assert per_vehicle == pytest.approx(want / 21)
        assert kappa == pytest.approx(want / r.metrics["vehicle_km"])
    assert events_at(auto.metrics, tau, 21)[1] < 0.5 * events_at(idm.metrics, tau, 21)[1]


def free_road_presses(ego: pd.DataFrame) -> int:
    """Brake presses (rising edges above 5 %) with the leader not looming: opening, or a
    time to collision above 10 s."""
    pressed = (ego["brake"] > 0.05).to_numpy()
    rows = ego.iloc[np.flatnonzero(pressed[1:] & ~pressed[:-1]) + 1]
    closing = rows["speed_mps"] - rows["leader_speed_mps"]
    return int(((closing <= 0.0) | (rows["gap_m"] > 10.0 * closing)).sum())


@pytest.mark.parametrize("key", ["brake_for_leader_only", "haptic_foot_stays"])
def test_a_haptic_driver_who_slows_on_the_engine_stops_braking_on_a_free_road(
    ring_scenario, tmp_path, key
):
    """Population 31's participant 11 (reaction time 1.3 s, learning rate 7.6/s)
    dissipates the jam with the haptic pedal, learns to want half the limit and drops 45 m
    behind the flow. Slowing down to that speed with the brake (both keys off: the model
    before) their speed control oscillates, a press every few seconds with nothing ahead;
    leaving those slowings to the engine, the speed settles and the brake stays off."""
    seen = {}
    for on in (False, True):
        driver = ring_scenario.driver.model_copy(
            update={"brake_for_leader_only": False, "haptic_foot_stays": False, key: on}
        )
        scn = short(ring_scenario, 300.0, seed=31)
        r = run_session(
            scn.model_copy(update={"participant": 11, "driver": driver}),
            "haptic",
            tmp_path / f"{on}",
        )
        ego = read_table(r.out_dir, "ego")
        after = ego[(ego["t_s"] >= 150.0) & (ego["t_s"] < 300.0)]
        assert r.metrics["jam_dissipated"] and after["gap_m"].mean() > 30.0
        seen[on] = (free_road_presses(after), after["speed_mps"].std())
    assert seen[False][0] >= 15 and seen[True][0] == 0
    assert seen[True][1] < 0.5 * seen[False][1]
