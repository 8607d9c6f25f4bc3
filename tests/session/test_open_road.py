"""An open-road session with equipped cars, with real SUMO."""

import json

import numpy as np
import pandas as pd
import pytest
from pydantic import ValidationError

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.scenario.schema import ScenarioError
from hsc_cosim.session.open_road import run_open_road_session
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    scn = HighwayScenario(
        duration_s=240.0,
        penetration=0.2,
        network={"length_m": 2500.0, "ramp_at_m": 1000.0},
        jam_trigger={"time_s": 100.0, "position_m": 2000.0},
    )
    return scn, run_open_road_session(scn, tmp_path_factory.mktemp("hw") / "run")


def test_equipped_cars_drive_without_teleports_or_collisions(short_run):
    _, r = short_run
    info = r.run_info
    assert info["teleports"] == 0 and info["sumo_collisions"] == []
    assert info["equipped_inserted"] > 20 and info["equipped_over_slots"] == 0
    assert info["jam_trigger_vehicle"]  # a car was slowed down
    run = json.loads((r.out_dir / "run.json").read_text())
    assert run["vehicles_inserted"] == info["vehicles_inserted"] > 200


def test_trajectories_mark_equipped_cars(short_run):
    scn, r = short_run
    traj = pd.read_parquet(r.out_dir / "trajectories.parquet")
    assert len(traj) == r.run_info["trajectory_rows"]
    share = traj.groupby("veh_id")["is_ego"].first().mean()
    assert 0.1 < share < 0.3  # the 20 % penetration, drawn by SUMO
    equipped = traj[traj.is_ego]
    # equipped cars follow the road: never above the highway limit by more than rounding
    assert equipped["speed_mps"].max() <= scn.network.speed_limit_mps + 0.5
    assert (traj.groupby("veh_id")["lane"].nunique() > 1).any()  # lane changes happen
    assert np.isfinite(traj["speed_mps"]).all()


@pytest.mark.parametrize("condition", ["manual", "haptic"])
def test_equipped_cars_with_synthetic_drivers(tmp_path, condition):
    scn = HighwayScenario(
        duration_s=150.0,
        penetration=0.2,
        condition=condition,
        network={"length_m": 2000.0, "ramp_at_m": 800.0},
        jam_trigger={"time_s": 60.0, "position_m": 1500.0},
    )
    info = run_open_road_session(scn, tmp_path / condition).run_info
    assert info["condition"] == condition and info["equipped_inserted"] > 10
    assert info["teleports"] == 0 and info["sumo_collisions"] == []
    traj = pd.read_parquet(tmp_path / condition / "trajectories.parquet")
    ego = traj[traj.is_ego]
    assert ego["speed_mps"].max() > 15.0  # the drivers drive at highway speeds


def test_without_edge_emissions_the_fuel_is_unknown_and_trips_carry_none(tmp_path, short_run):
    """``metrics.emissions: false`` spares SUMO its emission model (no edge output, no
    emission device on any car): fuel is then undefined, never zero; the default run's
    trips carry no per-car emissions either (the edge output has them)."""
    scn = HighwayScenario(
        duration_s=60.0,
        penetration=0.2,
        metrics={"emissions": False, "warmup_s": 20.0},
        network={"length_m": 1500.0, "ramp_at_m": 600.0},
        jam_trigger={"enabled": False},
    )
    r = run_open_road_session(scn, tmp_path / "run")
    assert "emissions.csv" not in r.run_info["files"]
    assert r.metrics["fuel_ml_per_km"] is None
    assert "metrics.emissions is false: no fuel_ml_per_km" in r.metrics["warnings"]
    _, default = short_run
    assert "emissions.csv" in default.run_info["files"]
    assert default.metrics["fuel_ml_per_km"] > 0
    assert "<emissions" not in (default.out_dir / "tripinfo.xml").read_text()


def test_highway_scenario_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: highway\npenetration: 1.5\n")
    with pytest.raises(ScenarioError, match="penetration"):
        load_scenario(bad)
    bad.write_text("kind: highway\nnetwork: {length_m: 1000, ramp_at_m: 900}\n")
    with pytest.raises(ScenarioError, match="ramp"):
        load_scenario(bad)


def test_highway_study_cli(tmp_path):
    from hsc_cosim.cli import main

    out = tmp_path / "study"
    yaml = tmp_path / "hw.yaml"
    yaml.write_text(
        "kind: highway\nnetwork: {length_m: 2000.0, ramp_at_m: 800.0}\n"
        "jam_trigger: {time_s: 60.0, position_m: 1500.0}\n"
    )
    args = [
        "study",
        str(yaml),
        "--duration",
        "150",
        "--penetrations",
        "0,0.1",
        "--conditions",
        "automated",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    metrics = pd.read_csv(out / "metrics.csv")
    assert list(metrics["session"]) == ["p0-automated", "p0.1-automated"]
    assert (metrics["status"] == "ok").all()
    assert metrics.loc[0, "equipped_share"] == 0.0 and metrics.loc[1, "equipped_share"] > 0.02
    pngs = {p.stem for p in (out / "figures").glob("*.png")}
    assert {
        "speed_std_mps",
        "flow_veh_per_h",
        "fuel_ml_per_km",
        "collisions",
        "emergency_brakings",
        "safety_interventions",
    } <= pngs
    assert "equipped [%]" in (out / "report.md").read_text()
    assert 10.0 < metrics.loc[0, "fuel_ml_per_km"] < 300.0  # HBEFA passenger car, l/100 km x 10
    assert main([*args, "--penetrations", "0,2"]) == 2
    assert main([*args, "--conditions", "idm"]) == 2


def test_penetration_study_over_controllers_and_traffic_seeds(tmp_path):
    """A study crosses rates x controllers x seeds (0 % once per seed, the baseline of
    every line) and reports means with 95 % intervals over seeds and paired changes."""
    from hsc_cosim.cli import main

    out = tmp_path / "study"
    yaml = tmp_path / "ring.yaml"
    yaml.write_text(
        "kind: highway\nduration_s: 120.0\n"
        "network: {layout: ring, length_m: 1000.0, lanes: 1, speed_limit_mps: 30.0}\n"
        "traffic: {density_veh_per_km_lane: 35.0, accel_mps2: 0.5, decel_mps2: 1.5, "
        "tau_s: 1.5}\njam_trigger: {enabled: false}\nmetrics: {warmup_s: 60.0, slow_mps: 5.0}\n"
        "controller: {u_mps: 30.0, window_s: 30.0}\n"
    )
    args = [
        "study",
        str(yaml),
        "--penetrations",
        "0,0.2",
        "--conditions",
        "automated",
        "--controllers",
        "follower_stopper,pi_saturation",
        "--traffic-seeds",
        "3-4",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    metrics = pd.read_csv(out / "metrics.csv")
    assert sorted(metrics["session"]) == sorted(
        [
            "p0-automated-s3",
            "p0-automated-s4",
            "p0.2-automated-follower_stopper-s3",
            "p0.2-automated-follower_stopper-s4",
            "p0.2-automated-pi_saturation-s3",
            "p0.2-automated-pi_saturation-s4",
        ]
    )
    assert (metrics["status"] == "ok").all()
    run = json.loads((out / "runs" / "p0.2-automated-pi_saturation-s4" / "run.json").read_text())
    assert run["scenario"]["controller"]["kind"] == "pi_saturation" and run["seed"] == 4
    assert run["scenario"]["controller"]["window_s"] == 30.0  # the rest of the scenario's
    summary = pd.read_csv(out / "summary.csv")
    std = summary[summary["metric"] == "speed_std_mps"]
    assert set(zip(std["controller"], std["penetration"], strict=True)) == {
        ("follower_stopper", 0.0),
        ("follower_stopper", 0.2),
        ("pi_saturation", 0.0),
        ("pi_saturation", 0.2),
    }
    assert (std["n"] == 2).all()
    assert (std["ci_low"] <= std["mean"]).all() and (std["mean"] <= std["ci_high"]).all()
    assert (std.loc[std["penetration"] == 0, "change"] == 0).all()
    seeds = metrics.set_index("session")["speed_std_mps"]
    pi = std[(std["controller"] == "pi_saturation") & (std["penetration"] == 0.2)].iloc[0]
    expected = np.mean(
        [
            seeds[f"p0.2-automated-pi_saturation-s{s}"] / seeds[f"p0-automated-s{s}"] - 1.0
            for s in (3, 4)
        ]
    )
    assert pi["change"] == pytest.approx(expected)
    report = (out / "report.md").read_text()
    assert "Change against 0 %" in report and "| pi_saturation | automated | 20 | 2 |" in report
    assert (out / "figures" / "lane_time_space.png").exists()
    for bad in (
        ["--controllers", "pid"],
        ["--controllers", "pi_saturation,pi_saturation"],
        ["--traffic-seeds", "1-99999999999"],
        ["--traffic-seeds", "x"],
    ):
        assert main([*args, "--force", *bad]) == 2
    assert main(["study", str(RING_YAML), "--controllers", "pi_saturation"]) == 2


def test_silent_failure_of_every_equipped_sensor_on_the_highway(tmp_path):
    """From failure.time_s the automated cars read a free road and drive into their
    leaders; the session runs on and counts collisions after the failure."""
    scn = HighwayScenario(
        duration_s=200.0,
        penetration=0.2,
        condition="automated",
        network={"layout": "ring", "length_m": 1000.0, "lanes": 1, "speed_limit_mps": 30.0},
        traffic={
            "density_veh_per_km_lane": 35.0,
            "accel_mps2": 0.5,
            "decel_mps2": 1.5,
            "tau_s": 1.5,
        },
        jam_trigger={"enabled": False},
        metrics={"warmup_s": 60.0},
        controller={"u_mps": 30.0, "kind": "pi_saturation"},
        failure={"enabled": True, "time_s": 150.0},
    )
    r = run_open_road_session(scn, tmp_path / "run")
    assert r.run_info["ended_by"] == "duration" and r.run_info["end_time_s"] >= 199.0
    assert r.run_info["failure_time_s"] == 150.0
    contacts = r.run_info["ego_contacts"]
    assert contacts and min(c["t_s"] for c in contacts) >= 150.0  # none before the failure
    assert r.metrics["collisions_after_failure"] == len(contacts) == r.metrics["collisions"]
    with pytest.raises(ValidationError, match=r"failure\.time_s"):
        HighwayScenario(duration_s=100.0, failure={"enabled": True, "time_s": 150.0})


def test_emergency_brakings_are_read_from_sumo_warnings(tmp_path):
    from hsc_cosim.metrics.open_road import emergency_brakings

    log = tmp_path / "sumo.log"
    line = (
        "Warning: Vehicle '{}' performs emergency braking on lane 'a_0' with decel=9.00, "
        "wished=4.50, severity=1.00, time={}.\n"
    )
    times = {"l0.3": (612.3, 612.4, 612.5, 640.0), "l1.1": (612.4,)}
    log.write_text(
        "".join(line.format(v, t) for v, ts in times.items() for t in ts)
        + "Warning: Teleporting vehicle 'x'; collision, time=5.00.\n"
    )
    # one braking per run of warnings of one car (SUMO warns every step of it)
    assert emergency_brakings(log) == [("l0.3", 612.3), ("l1.1", 612.4), ("l0.3", 640.0)]
    assert emergency_brakings(tmp_path / "none.log") == []


def test_closed_ring_layout_has_no_bottleneck_and_waves(tmp_path):
    scn = HighwayScenario(
        duration_s=300.0,
        penetration=0.1,
        condition="automated",
        network={"layout": "ring", "length_m": 2000.0, "lanes": 2, "speed_limit_mps": 30.0},
        traffic={
            "density_veh_per_km_lane": 35.0,
            "accel_mps2": 0.5,
            "decel_mps2": 1.5,
            "tau_s": 1.5,
        },
        jam_trigger={"enabled": False},
        controller={"u_mps": 30.0},
    )
    r = run_open_road_session(scn, tmp_path / "ring")
    info = r.run_info
    assert info["layout"] == "ring" and info["vehicles_placed"] == 140
    assert info["vehicles_inserted"] == 140  # every car at once, at the start
    assert info["teleports"] == 0 and info["sumo_collisions"] == [] and info["ego_contacts"] == []
    traj = pd.read_parquet(r.out_dir / "trajectories.parquet")
    assert traj.groupby("t_s").size().eq(140).all()  # nobody enters or leaves
    assert 0.05 < traj.groupby("veh_id")["is_ego"].first().mean() < 0.2
    m = r.metrics
    # the road's flow is density times mean speed: q = N v / L
    assert m["flow_veh_per_h"] == pytest.approx(
        140 * m["mean_speed_mps"] / info["road_length_m"] * 3600.0
    )
    assert m["speed_std_mps"] > 0.5  # the uniform start does not stay uniform


def test_open_road_sensor_measures_bumper_to_bumper(tmp_path):
    """``getLeader`` leaves out the follower's minGap; the sensor adds it back."""
    import libsumo
    from hsc_cosim.sumo_net.ring import build_ring

    from hsc_cosim.sumo.bridge import SumoBridge

    ring = build_ring(tmp_path, 100.0, 1, 10.0)
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" length="4.5" minGap="3.0" speedDev="0"/>'
        + "".join(ring.route_lines(5))
        + '<vehicle id="a" type="t" route="from_right" depart="0" departPos="50"/>'
        '<vehicle id="b" type="t" route="from_right" depart="0" departPos="20"/></routes>'
    )
    bridge = SumoBridge(ring.net_file, routes, 0.1, 1, tmp_path / "log", equipped_type="t")
    try:
        bridge.step()
        out = [np.zeros(1) for _ in range(4)]
        bridge.leaders(["b"], 200.0, *out, {})
        _, gap, _, limit = (float(x[0]) for x in out)
        pos = {v: libsumo.vehicle.getLanePosition(v) for v in ("a", "b")}
    finally:
        bridge.close()
    assert gap == pytest.approx(pos["a"] - 4.5 - pos["b"], abs=1e-6)
    assert limit == pytest.approx(10.0)


def test_phantom_benchmark_scenarios_load():
    from tests.conftest import ROOT

    three = load_scenario(ROOT / "scenarios" / "phantom_highway.yaml")
    one = load_scenario(ROOT / "scenarios" / "phantom_highway_1lane.yaml")
    assert three.network.layout == one.network.layout == "ring"
    assert (three.network.lanes, one.network.lanes) == (3, 1)
    assert not three.jam_trigger.enabled and three.metrics.slow_mps == 5.0
    assert three.controller.safety_decel_mps2 > 0  # the highway default: the layer is on


def test_equipped_cars_follow_sumo_until_the_chains_take_over(tmp_path):
    ring = {
        "duration_s": 200.0,
        "penetration": 0.1,
        "network": {"layout": "ring", "length_m": 2000.0, "lanes": 2, "speed_limit_mps": 30.0},
        "traffic": {"accel_mps2": 0.5, "decel_mps2": 1.5, "tau_s": 1.5},
        "jam_trigger": {"enabled": False},
    }
    late = HighwayScenario(**ring, controller={"kind": "pi_saturation", "start_s": 150.0})
    r = run_open_road_session(late, tmp_path / "late")
    bare = run_open_road_session(HighwayScenario(**ring), tmp_path / "bare", bare=True)
    assert r.run_info["equipped_seated"] == r.run_info["equipped_inserted"] > 5
    a, b = (pd.read_parquet(x.out_dir / "trajectories.parquet") for x in (r, bare))
    before = a["t_s"] < 150.0
    pd.testing.assert_frame_equal(
        a[before].reset_index(drop=True), b[b["t_s"] < 150.0].reset_index(drop=True)
    )
    ego_after = a[~before & a["is_ego"]]["speed_mps"].to_numpy()
    assert not np.array_equal(ego_after, b[(b["t_s"] >= 150.0) & b["is_ego"]]["speed_mps"])


def test_the_registry_names_every_metric_of_a_highway_session(short_run):
    from hsc_cosim.metrics.open_road import open_road_metrics
    from hsc_cosim.metrics.registry import OTHER_KEYS, metric_keys

    _, r = short_run
    computed = set(open_road_metrics(r.out_dir)) - set(OTHER_KEYS)
    assert computed <= set(metric_keys("highway")) and "speed_std_mps" in computed
