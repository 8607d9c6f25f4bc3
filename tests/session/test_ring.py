"""Integration tests with the real SUMO through libsumo."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from hsc_cosim.sumo_net.ring import build_ring

from hsc_cosim.models.pedal_sources import ConstantPedals
from hsc_cosim.scenario.load import Override, load_scenario
from hsc_cosim.session.ring import run_session
from hsc_cosim.storage.rundir import read_table
from tests.conftest import RING_YAML, ROOT

pytestmark = pytest.mark.sumo


def test_ring_length_within_tolerance(tmp_path):
    for radius in (42.0, 20.0, 100.0):
        ring = build_ring(tmp_path / f"r{radius}", radius_m=radius)
        assert abs(ring.length_m / (2 * math.pi * radius) - 1) < 1e-3
    assert ring.net_file.exists()


def test_net_ring_command_writes_network(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "net",
            "ring",
            "--radius",
            "42",
            "--lanes",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "ring.net.xml").exists()
    assert "264.06" in proc.stdout


def test_21_cars_circulate_480_s_without_teleport(session_runs):
    for (condition, seed), res in session_runs.items():
        traj = read_table(res.out_dir, "trajectories")
        assert res.run_info["teleports"] == 0, (condition, seed)
        assert res.run_info["end_time_s"] == pytest.approx(480.0)
        counts = traj.groupby("t_s").size()
        assert (counts == 21).all()
        final = traj[traj.t_s == traj.t_s.max()]
        assert final.s_m.min() > 3 * res.run_info["ring_length_m"]  # every car did laps
        assert res.metrics["collisions"] == 0


def test_ego_speed_override_is_exact(session_runs):
    res = session_runs["automated", 1]
    ego = read_table(res.out_dir, "ego")
    traj = read_table(res.out_dir, "trajectories")
    me = traj[traj.is_ego].sort_values("t_s")
    applied = ego.applied_speed_mps.to_numpy()[:-1]
    np.testing.assert_array_equal(ego.speed_mps.to_numpy()[1:], applied)
    # SUMO moved the ego by exactly speed * step (Euler position update)
    moved = np.diff(me.s_m.to_numpy())
    np.testing.assert_allclose(moved, applied * res.run_info["step_length_s"], atol=1e-9)
    assert applied.max() > 4.0


def test_idm_baseline_keeps_waves_and_automation_dissipates(session_runs):
    for seed in (1, 2):
        idm = session_runs["idm", seed].metrics
        auto = session_runs["automated", seed].metrics
        assert idm["jam_lifetime_s"] == pytest.approx(405.0)
        assert not idm["jam_lifetime_s"] < 405.0
        assert idm["platoon_speed_std_mps"] > 1.5
        assert auto["jam_lifetime_s"] < 405.0
        assert auto["platoon_speed_std_mps"] < 0.5 * idm["platoon_speed_std_mps"]
        # the automated ego follows closely (paper: about 6.5 m) at about 4-5 m/s
        assert 4.5 < auto["ego_mean_gap_m"] < 7.0
        assert 3.5 < auto["mean_speed_mps"] < 5.5


def test_seeds_give_different_sessions(session_runs):
    a = read_table(session_runs["idm", 1].out_dir, "trajectories")
    b = read_table(session_runs["idm", 2].out_dir, "trajectories")
    assert not np.allclose(a.speed_mps.to_numpy(), b.speed_mps.to_numpy())


def test_forced_collision_is_detected(tmp_path, ring_scenario):
    scn = ring_scenario.model_copy(update={"duration_s": 120.0})
    res = run_session(scn, "automated", tmp_path / "crash", pedal_input=ConstantPedals(1.0))
    assert res.run_info["ended_by"] == "collision"
    contact = res.run_info["ego_contacts"][0]
    assert 0.0 < contact["t_s"] < 120.0
    assert contact["gap_m"] <= 0.0
    assert res.metrics["collisions"] == 1
    ego = read_table(res.out_dir, "ego")
    assert ego.gap_m.iloc[-1] <= 0.0 < ego.gap_m.iloc[-2]

    cont = run_session(
        scn.model_copy(update={"collision_action": "continue"}),
        "automated",
        tmp_path / "crash-continue",
        pedal_input=ConstantPedals(1.0),
    )
    assert cont.run_info["ended_by"] == "duration"
    assert cont.metrics["collisions"] >= 1


def _cli_run(seed: int, out, fmt="parquet") -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "run",
            str(RING_YAML),
            "--seed",
            str(seed),
            "--duration",
            "60",
            "--out",
            str(out),
            "--format",
            fmt,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_parallel_processes_do_not_share_files_and_are_deterministic(tmp_path):
    procs = {(s, i): _cli_run(s, tmp_path / f"p{s}-{i}") for s in (1, 2) for i in (0, 1)}
    for key, p in procs.items():
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, (key, err)
    frames = {
        k: pd.read_parquet(tmp_path / f"p{k[0]}-{k[1]}" / "trajectories.parquet") for k in procs
    }
    pd.testing.assert_frame_equal(frames[1, 0], frames[1, 1])
    pd.testing.assert_frame_equal(frames[2, 0], frames[2, 1])
    assert not frames[1, 0].speed_mps.equals(frames[2, 0].speed_mps)
    for key in procs:
        run = json.loads((tmp_path / f"p{key[0]}-{key[1]}" / "run.json").read_text())
        assert run["seed"] == key[0]


def test_csv_format_matches_parquet(tmp_path):
    p = _cli_run(3, tmp_path / "csv", "csv")
    q = _cli_run(3, tmp_path / "pq")
    assert p.wait(timeout=300) == 0 and q.wait(timeout=300) == 0
    a = read_table(tmp_path / "csv", "trajectories")
    b = read_table(tmp_path / "pq", "trajectories")
    assert (tmp_path / "csv" / "trajectories.csv").exists()
    np.testing.assert_allclose(a.speed_mps, b.speed_mps, rtol=1e-8)
    assert list(a.veh_id) == list(b.veh_id.astype(str))


def test_eidm_traffic_runs_without_teleports(tmp_path, ring_scenario):
    traffic = ring_scenario.traffic.model_copy(update={"car_follow_model": "EIDM"})
    scn = ring_scenario.model_copy(update={"duration_s": 120.0, "traffic": traffic})
    res = run_session(scn, "idm", tmp_path / "eidm")
    routes = (tmp_path / "eidm" / "sumo" / "ring.rou.xml").read_text()
    assert routes.count('carFollowModel="EIDM"') == 21
    assert res.run_info["teleports"] == 0
    assert res.metrics["collisions"] == 0


def test_traffic_awareness_gives_sumos_driverstate_device(tmp_path, ring_scenario):
    """``traffic.awareness`` below 1 equips every SUMO car with the driverstate device at
    that fixed awareness: the same seed then gives other trajectories."""
    runs = {}
    for awareness in (1.0, 0.8):
        traffic = ring_scenario.traffic.model_copy(update={"awareness": awareness})
        scn = ring_scenario.model_copy(update={"duration_s": 120.0, "traffic": traffic})
        runs[awareness] = run_session(scn, "idm", tmp_path / f"aw{awareness}")
    routes = (tmp_path / "aw0.8" / "sumo" / "ring.rou.xml").read_text()
    assert routes.count('"device.driverstate.initialAwareness" value="0.8"') == 21
    assert "driverstate" not in (tmp_path / "aw1.0" / "sumo" / "ring.rou.xml").read_text()
    a, b = (read_table(tmp_path / f"aw{x}", "trajectories") for x in (1.0, 0.8))
    assert len(a) == len(b) and not np.allclose(a.speed_mps, b.speed_mps)
    assert runs[0.8].metrics["collisions"] == 0


@pytest.mark.sumo
def test_the_rings_own_rows_are_sumos_fcd(tmp_path):
    """The ring records every car from its sensor (no FCD output): positions from the
    lane geometry, speeds and accelerations from SUMO's getters. Against SUMO's own FCD
    of the same network and routes (every car SUMO-driven, deterministic): positions to
    1 cm, speeds and accelerations to float32."""
    import subprocess

    import pyarrow.parquet as pq
    import sumolib

    run = tmp_path / "idm"
    scn = load_scenario(RING_YAML, Override("duration_s", 60.0, "test"))
    info = run_session(scn, "idm", run).run_info
    s = run / "sumo"
    subprocess.run(
        [
            sumolib.checkBinary("sumo"),
            "-n",
            str(s / "ring.net.xml"),
            "-r",
            str(s / "ring.rou.xml"),
            "--step-length",
            "0.1",
            "--end",
            str(info["end_time_s"]),
            "--seed",
            str(info["sumo_seed"]),
            "--time-to-teleport",
            "-1",
            "--no-step-log",
            "true",
            "--fcd-output",
            str(tmp_path / "fcd.parquet"),
            "--fcd-output.attributes",
            "x,y,speed,acceleration",
        ],
        check=True,
        capture_output=True,
    )
    fcd = pq.read_table(tmp_path / "fcd.parquet").to_pandas()
    fcd["t_s"] = (fcd["timestep_time"] + 0.1).round(6)
    mine = read_table(run, "trajectories")
    mine["t_s"] = mine["t_s"].round(6)
    both = mine.merge(fcd, left_on=["t_s", "veh_id"], right_on=["t_s", "vehicle_id"])
    assert len(both) == len(mine) == 21 * 600
    assert np.hypot(both["x_m"] - both["vehicle_x"], both["y_m"] - both["vehicle_y"]).max() < 0.01
    for ours, sumos in (("speed_mps", "vehicle_speed"), ("accel_mps2", "vehicle_acceleration")):
        assert np.allclose(both[ours], both[sumos].astype(np.float32), rtol=0, atol=1e-6)
