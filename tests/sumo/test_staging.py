"""A researcher's own ``.sumocfg``: read, refused in one line, staged into a run directory and
run by the real SUMO without writing into the user's folder; the equipped draw is nested."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import sumolib

from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.scenario.sumo_files import SumocfgError
from hsc_cosim.scenario.sumocfg import equipped, read_sumocfg
from hsc_cosim.sumo.routes import build_road
from hsc_cosim.sumo.staging import stage

pytestmark = pytest.mark.sumo  # the fixture builds its network with SUMO's netconvert


@pytest.fixture
def user_folder(tmp_path):
    return make_user_folder(tmp_path)


def make_user_folder(base):
    """A user's scenario folder: a network, routes, a detector writing beside itself, GUI
    settings and a tripinfo output named in the configuration."""
    folder = base / "mine"
    (folder / "net").mkdir(parents=True)
    scn = HighwayScenario(
        duration_s=60.0,
        network={"length_m": 1500.0, "ramp_at_m": 600.0},
        jam_trigger={"enabled": False},
    )
    hw = build_road(scn, folder / "net", folder / "net" / "demand.rou.xml", {})
    lane = f"{hw.main_route[0]}_0"
    (folder / "det.add.xml").write_text(
        f'<additional><inductionLoop id="d0" lane="{lane}" pos="50" period="30" '
        f'file="det_out.xml"/></additional>\n'
    )
    (folder / "view.xml").write_text("<viewsettings/>\n")
    (folder / "my.sumocfg").write_text(f"""<configuration>
  <input>
    <net-file value="net/{hw.net_file.name}"/>
    <route-files value="net/demand.rou.xml"/>
    <additional-files value="det.add.xml"/>
  </input>
  <time><begin value="0"/><end value="60"/><step-length value="0.1"/></time>
  <output><tripinfo-output value="trips.xml"/></output>
  <gui_only><gui-settings-file value="view.xml"/><start value="true"/></gui_only>
</configuration>
""")
    return folder


def test_a_configuration_is_read_as_sumo_reads_it(user_folder):
    cfg = read_sumocfg(user_folder / "my.sumocfg")
    assert cfg.number("end") == 60.0 and cfg.number("step-length") == 0.1
    assert [p.name for p in cfg.input_files()][1:] == ["demand.rou.xml", "det.add.xml"]
    assert all(p.is_absolute() and p.is_file() for p in cfg.input_files())


def test_a_staged_configuration_runs_and_writes_only_into_the_run(user_folder, tmp_path):
    before = sorted(p.name for p in user_folder.rglob("*"))
    staged, changes = stage(read_sumocfg(user_folder / "my.sumocfg"), tmp_path / "run" / "sumo")
    assert set(changes["dropped"]) == {"gui-settings-file", "start"}
    assert changes["redirected"] == {
        "tripinfo-output": "sumo/outputs/trips.xml",
        f"{user_folder / 'det.add.xml'}: inductionLoop d0 file": "sumo/outputs/det_out.xml",
    }
    assert changes["copied"] == {str(user_folder / "det.add.xml"): "sumo/inputs/det.add.xml"}
    subprocess.run(
        [sumolib.checkBinary("sumo"), "-c", str(staged), "--no-step-log", "true"],
        check=True,
        capture_output=True,
    )
    run = tmp_path / "run" / "sumo"
    assert (run / "outputs" / "trips.xml").is_file() and (run / "outputs" / "det_out.xml").is_file()
    assert sorted(p.name for p in user_folder.rglob("*")) == before  # nothing written there


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda t: t.replace('"det.add.xml"', '"gone.add.xml"'), "gone.add.xml does not exist"),
        (
            lambda t: t.replace("<input>", '<input><remote-port value="8813"/>'),
            "remote-port: cannot be honoured",
        ),
        (lambda t: t[:40], "SUMO refuses it: "),
        (
            lambda t: t.replace("<input>", '<input><n value="other.net.xml"/>'),
            "SUMO refuses it: Could not set option 'net-file' (probably defined twice).",
        ),
        (
            lambda t: t.replace('<end value="60"/>', '<end value="soon"/>'),
            "end: 'soon' is not a time SUMO reads",
        ),
    ],
)
def test_a_configuration_that_cannot_run_is_refused_in_one_line(user_folder, edit, needle):
    cfg = user_folder / "my.sumocfg"
    cfg.write_text(edit(cfg.read_text()))
    with pytest.raises(SumocfgError, match=r"my\.sumocfg") as err:
        read_sumocfg(cfg).number("end")
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_missing_configuration_is_refused(tmp_path):
    with pytest.raises(SumocfgError, match="no such SUMO configuration file"):
        read_sumocfg(tmp_path / "none.sumocfg")


def test_the_equipped_sets_are_nested_across_shares_and_near_the_share():
    ids = [f"veh{i}" for i in range(20000)]
    sets = {share: {v for v in ids if equipped(v, 7, share)} for share in (0.02, 0.05, 0.1)}
    assert sets[0.02] <= sets[0.05] <= sets[0.1]
    for share, chosen in sets.items():  # binomial: 4 standard deviations
        sd = (share * (1 - share) / len(ids)) ** 0.5
        assert abs(len(chosen) / len(ids) - share) < 4 * sd
    assert {v for v in ids if equipped(v, 8, 0.05)} != sets[0.05]  # another seed, other cars
    assert not any(equipped(v, 7, 0.0) for v in ids)


# ---- sessions on a researcher's configuration -------------------------------------------


def _run(cfg, out, **keys):
    from hsc_cosim.scenario.load import Override, load_scenario
    from hsc_cosim.session.open_road import run_open_road_session

    ovs = [Override(k, v, k) for k, v in keys.items()]
    return run_open_road_session(load_scenario(cfg, *ovs), out)


def _equipped_ids(run) -> set[str]:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    t = pq.read_table(run / "trajectories.parquet", columns=["veh_id", "is_ego"])
    return set(pc.unique(t.filter(t["is_ego"])["veh_id"]).to_pylist())


@pytest.fixture(scope="module")
def rate_runs(tmp_path_factory):
    """The highway builder's output written as a .sumocfg, run at three shares."""
    folder = tmp_path_factory.mktemp("cfg")
    user = make_user_folder(folder)
    cfg = user / "my.sumocfg"
    runs = {
        p: _run(cfg, folder / f"p{p}", penetration=p, max_equipped=6, **{"metrics.warmup_s": 10.0})
        for p in (0.0, 0.1, 0.3)
    }
    return user, runs


def test_a_configuration_runs_with_its_own_options_and_lists_what_was_added(rate_runs):
    user, runs = rate_runs
    info = runs[0.1].run_info
    assert info["kind"] == "sumocfg" and info["ended_by"] == "duration"
    assert info["end_time_s"] == pytest.approx(60.0)  # the cfg's end
    assert info["scenario"]["step_length_s"] == 0.1
    added = info["sumocfg"]["added"]
    assert "--collision.action" in added and "--fcd-output" in added
    assert "--time-to-teleport" not in added  # the cfg's (SUMO's) teleporting is honoured
    assert set(info["inputs"]) == {
        str(p) for p in (user / "my.sumocfg", *read_sumocfg(user / "my.sumocfg").input_files())
    }
    assert (runs[0.1].out_dir / "sumo" / "outputs" / "det_out.xml").is_file()


def test_the_equipped_share_and_the_nested_sets_across_rates(rate_runs):
    _, runs = rate_runs
    sets = {p: _equipped_ids(r.out_dir) for p, r in runs.items()}
    assert not sets[0.0] and sets[0.1] and sets[0.1] <= sets[0.3]
    n = runs[0.3].metrics["vehicles"]
    for p in (0.1, 0.3):  # binomial: 4 standard deviations
        assert abs(len(sets[p]) / n - p) < 4 * (p * (1 - p) / n) ** 0.5
        assert runs[p].run_info["equipped_inserted"] == len(sets[p])


def test_slots_are_freed_when_equipped_cars_arrive(rate_runs):
    _, runs = rate_runs
    info = runs[0.3].run_info
    assert info["equipped_seated"] > 6  # more cars than the chain's six slots drove in it
    assert info["equipped_over_slots"] + info["equipped_seated"] == info["equipped_inserted"]
    assert info["teleports"] == 0 and not info["sumo_collisions"]


def test_network_metrics_come_from_sumo_outputs(rate_runs):
    _, runs = rate_runs
    m = runs[0.3].metrics
    for key in (
        "speed_std_mps",
        "flow_veh_per_h",
        "travel_time_s",
        "fuel_ml_per_km",
        "co2_g_per_km",
        "equipped_speed_std_mps",
        "plain_travel_time_s",
    ):
        assert m[key] is not None and m[key] > 0, key
    assert m["collisions"] == 0 and m["teleports"] == 0
    edges = m["per_edge"]
    assert edges and all(not e.startswith(":") for e in edges)
    assert all(0 <= e["stop_and_go_share"] <= 1 for e in edges.values() if "speed_std_mps" in e)


def test_without_equipped_cars_a_session_is_plain_sumo_row_for_row(rate_runs, tmp_path):
    import pyarrow.parquet as pq

    user, runs = rate_runs
    info = runs[0.0].run_info
    added = info["sumocfg"]["added"]
    plain = tmp_path / "plain.parquet"
    args = [a for a in added]
    args[args.index("--fcd-output") + 1] = str(plain)
    args[args.index("--tripinfo-output") + 1] = str(tmp_path / "trips.xml")
    args[args.index("--log") + 1] = str(tmp_path / "log.txt")
    subprocess.run(
        [
            sumolib.checkBinary("sumo"),
            "-c",
            str(user / "my.sumocfg"),
            *args,
            "--summary-output",
            str(tmp_path / "summary.xml"),
        ],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    ours = pq.read_table(runs[0.0].out_dir / "trajectories.parquet").to_pandas()
    sumo = pq.read_table(plain).to_pandas()
    sumo = sumo[sumo["timestep_time"] < info["end_time_s"] - 1e-9]
    assert len(ours) == len(sumo) > 1000
    assert (ours["veh_id"].to_numpy() == sumo["vehicle_id"].to_numpy()).all()
    assert (ours["speed_mps"].to_numpy() == sumo["vehicle_speed"].to_numpy()).all()
    assert (ours["pos_m"].to_numpy() == sumo["vehicle_pos"].to_numpy()).all()
    assert (ours["lane"].to_numpy() == sumo["vehicle_lane"].to_numpy()).all()


def test_bad_configurations_are_one_line_exit_2_and_nothing_written(user_folder, tmp_path, capsys):
    from hsc_cosim.cli import main

    cfg = user_folder / "my.sumocfg"
    for name, extra in (
        ("eq", "equipped: {types: [truck]}"),
        ("cls", "equipped: {classes: [bus]}"),
        ("route", "metrics: {route: [nowhere]}"),
    ):
        (user_folder / f"{name}.yaml").write_text(f"kind: sumocfg\nsumocfg: my.sumocfg\n{extra}\n")
    bad = cfg.read_text().replace("<input>", '<input><remote-port value="1"/>')
    (user_folder / "remote.sumocfg").write_text(bad)
    for path, needle in (
        (tmp_path / "none.sumocfg", "no such SUMO configuration"),
        (user_folder / "eq.yaml", "no vType 'truck'"),
        (user_folder / "cls.yaml", "no vehicle type is of classes bus"),
        (user_folder / "route.yaml", "no edge 'nowhere'"),
        (user_folder / "remote.sumocfg", "remote-port"),
    ):
        out = tmp_path / f"run-{path.stem}"
        assert main(["run", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
        assert not out.exists()


def _junction_folder(base, routes: str, options: str = ""):
    """A road of two edges through a priority junction, its demand and configuration."""
    folder = base / "junction"
    folder.mkdir()
    (folder / "n.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="300" y="0" type="priority"/>'
        '<node id="c" x="600" y="0"/><node id="d" x="300" y="-300"/></nodes>\n'
    )
    (folder / "e.edg.xml").write_text(
        '<edges><edge id="ab" from="a" to="b" numLanes="1" speed="15"/>'
        '<edge id="bc" from="b" to="c" numLanes="1" speed="15"/>'
        '<edge id="db" from="d" to="b" numLanes="1" speed="15"/></edges>\n'
    )
    subprocess.run(
        [
            sumolib.checkBinary("netconvert"),
            "-n",
            "n.nod.xml",
            "-e",
            "e.edg.xml",
            "-o",
            "j.net.xml",
            "--no-turnarounds",
        ],
        cwd=folder,
        check=True,
        capture_output=True,
    )
    (folder / "r.rou.xml").write_text(f"<routes>{routes}</routes>\n")
    (folder / "j.sumocfg").write_text(
        '<configuration><input><net-file value="j.net.xml"/><route-files value="r.rou.xml"/>'
        f'</input><time><begin value="0"/><end value="120"/></time>{options}</configuration>\n'
    )
    return folder / "j.sumocfg"


def test_the_sensor_sees_the_leader_across_a_junction(tmp_path):
    import libsumo

    from hsc_cosim.scenario.load import load_scenario
    from hsc_cosim.session.open_road import lookahead_m
    from hsc_cosim.sumo.bridge import SumoBridge

    cfg = _junction_folder(
        tmp_path,
        '<route id="r" edges="ab bc"/>'
        '<vehicle id="lead" route="r" depart="0" departSpeed="max"/>'
        '<vehicle id="follow" route="r" depart="4" departSpeed="max"/>',
    )
    scn = load_scenario(cfg)
    look = lookahead_m(scn)
    assert look >= 40.0**2 / (2 * 3.0)  # the stopping distance from the top speed
    bridge = SumoBridge(None, None, 1.0, 1, tmp_path / "log.txt", config_file=cfg)
    seen = 0
    try:
        for _ in range(60):
            bridge.step()
            ids = libsumo.vehicle.getIDList()
            if "follow" not in ids or "lead" not in ids:
                continue
            on = libsumo.vehicle.getRoadID
            rear = libsumo.vehicle.getLanePosition("lead") - libsumo.vehicle.getLength("lead")
            if on("follow") == "ab" and on("lead") == "bc" and rear > 0:  # a junction between
                z = [np.zeros(1) for _ in range(4)]
                bridge.leaders(["follow"], look, *z, {})
                want = libsumo.vehicle.getDrivingDistance("follow", "bc", rear)
                assert z[1][0] == pytest.approx(want, abs=0.01) and z[2][0] > 0
                seen += 1
    finally:
        bridge.close()
    assert seen >= 2


def test_a_car_that_teleports_leaves_the_chain_and_the_session_runs_on(tmp_path):
    routes = (
        '<route id="r" edges="ab bc"/>'
        '<vehicle id="blocker" route="r" depart="0"><stop lane="bc_0" endPos="100" '
        'duration="300"/></vehicle>'
        '<flow id="f" route="r" begin="2" end="30" period="3" departSpeed="max"/>'
    )
    cfg = _junction_folder(
        tmp_path, routes, '<processing><time-to-teleport value="8"/></processing>'
    )
    r = _run(cfg, tmp_path / "run", penetration=1.0, duration_s=120.0, step_length_s=0.5)
    info = r.run_info
    assert info["ended_by"] == "duration", info.get("error")
    assert info["teleports"] >= 1 and info["equipped_teleported"] >= 1
    assert "--time-to-teleport" not in info["sumocfg"]["added"]  # the cfg's own


def test_a_study_of_a_configuration_and_its_inputs_in_the_fingerprint(
    user_folder, tmp_path, capsys
):
    from hsc_cosim.cli import main

    cfg, out = user_folder / "my.sumocfg", tmp_path / "study"
    args = [
        "study",
        str(cfg),
        "--penetrations",
        "0,0.2",
        "--conditions",
        "automated",
        "--duration",
        "30",
        "--set",
        "metrics.warmup_s=5",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and "per_edge" not in rows[0] and "teleports" in rows[0]
    assert main([*args, "--resume"]) == 0  # the same inputs: nothing to do
    routes = user_folder / "net" / "demand.rou.xml"
    routes.write_text(routes.read_text() + "<!-- edited -->\n")
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "another study: inputs" in err and "demand.rou.xml" in err


def script_run(user: Path, added: list[str], out: Path, recording: str) -> dict:
    """A researcher's own libsumo loop over ``my.sumocfg`` for 60 s with the equipped
    cars' step listener; its metrics."""
    import libsumo

    from hsc_cosim.session.listener import EquippedCars

    libsumo.start(["sumo", "-c", str(user / "my.sumocfg"), *added])
    try:
        cars = EquippedCars(
            user / "my.sumocfg",
            out,
            {
                "penetration": 0.3,
                "max_equipped": 6,
                "metrics.warmup_s": 10.0,
                "output.recording": recording,
            },
        )
        listener = libsumo.addStepListener(cars)
        while libsumo.simulation.getTime() < 60.0 - 1e-9:
            libsumo.simulationStep()
        metrics = cars.close()
        libsumo.removeStepListener(listener)  # libsumo keeps it for the next simulation
    finally:
        libsumo.close()
    return metrics


def test_a_researchers_own_libsumo_script_attaches_the_equipped_cars(rate_runs, tmp_path):
    """The step listener in a script's own loop drives and records as our session does:
    the same options give the same trajectories, row for row, every second by default
    (the session's recording), and every step with ``output.recording: all``."""
    import pandas as pd

    user, runs = rate_runs
    ours = runs[0.3]
    added = list(ours.run_info["sumocfg"]["added"])
    for flag in ("--fcd-output", "--fcd-output.attributes", "--tripinfo-output", "--log"):
        i = added.index(flag)
        del added[i : i + 2]
    i = added.index("--device.fcd.period")  # SUMO's FCD device is the session's own
    del added[i : i + 2]
    key = ["t_s", "veh_id"]
    b = pd.read_parquet(ours.out_dir / "trajectories.parquet").sort_values(key)
    for recording in ("default", "all"):
        out = tmp_path / recording
        metrics = script_run(user, added, out, recording)
        info = json.loads((out / "run.json").read_text())
        assert info["listener"] and info["ended_by"] == "script_end"
        assert info["recording"]["setting"] == recording
        assert info["equipped_seated"] == ours.run_info["equipped_seated"] > 6
        a = pd.read_parquet(out / "trajectories.parquet").sort_values(key)
        seen = b[b["t_s"] <= a["t_s"].max() + 1e-9]
        if recording == "all":
            assert len(a) > 10 * len(seen)  # every step against every second
            a = a[a["t_s"].round(6).isin(set(seen["t_s"].round(6)))]
        assert len(a) == len(seen) > 250
        for col in ("t_s", "veh_id", "is_ego", "speed_mps", "pos_m", "lane"):
            assert (a[col].to_numpy() == seen[col].to_numpy()).all(), col
        assert metrics["vehicles"] == ours.metrics["vehicles"]
        assert metrics["equipped_share"] == ours.metrics["equipped_share"]
        if recording == "default":  # the same rows: the same numbers
            for k in ("speed_std_mps", "mean_speed_mps", "stop_and_go_share"):
                assert metrics[k] == ours.metrics[k], k
        else:  # every step against every second: within the recording's tolerance
            got = metrics["speed_std_mps"]
            assert got == pytest.approx(ours.metrics["speed_std_mps"], abs=0.28)


def test_the_registry_names_every_metric_of_a_configuration_session(rate_runs):
    from hsc_cosim.metrics.open_road import network_metrics
    from hsc_cosim.metrics.registry import OTHER_KEYS, metric_keys

    _, runs = rate_runs
    computed = set(network_metrics(runs[0.1].out_dir)) - set(OTHER_KEYS)
    assert computed <= set(metric_keys("sumocfg")) and "junction_collisions" in computed
