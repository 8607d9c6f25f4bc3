"""How a session ends and what it writes: metrics that fail fail the session, a network
that empties before the end, a session without a vehicle, the manifest (what it lists is a
regular file inside the run, the network included), replay of every kind of run, and the
step listener (added once, detached by ``close``, one writer a directory)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import sumo

from hsc_cosim.cli import main
from hsc_cosim.storage.rundir import verify_run
from hsc_cosim.sumo.bridge import SPEED_MODE_RULES
from tests.conftest import RING_YAML

CLI = [sys.executable, "-m", "hsc_cosim.cli"]
NETGENERATE = Path(sumo.SUMO_HOME) / "bin" / "netgenerate"


def cli(*args: object, timeout: float = 600, env: dict | None = None):
    return subprocess.run(
        [*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env
    )


def road_config(folder: Path, routes: str, end_s: float = 100.0) -> Path:
    """A SUMO configuration on a straight road of two 300 m edges (A0B0, B0C0; built by
    SUMO's netgenerate) with ``routes`` (the body of a route file) until ``end_s``."""
    folder.mkdir(parents=True, exist_ok=True)
    net = folder / "road.net.xml"
    subprocess.run(
        [
            str(NETGENERATE),
            "--grid",
            "--grid.x-number",
            "3",
            "--grid.y-number",
            "1",
            "--grid.length",
            "300",
            "--no-turnarounds",
            "true",
            "-o",
            str(net),
        ],
        check=True,
        capture_output=True,
    )
    (folder / "demand.rou.xml").write_text(
        f'<routes>\n  <vType id="car" vClass="passenger"/>\n{routes}</routes>\n'
    )
    cfg = folder / "road.sumocfg"
    cfg.write_text(f"""<configuration>
  <input><net-file value="road.net.xml"/><route-files value="demand.rou.xml"/></input>
  <time><begin value="0"/><end value="{end_s:g}"/><step-length value="0.1"/></time>
</configuration>
""")
    return cfg


# demand that stops at 30 s; the configuration ends at 100 s: the road is empty long before
EARLY = (
    '  <flow id="f" type="car" begin="0" end="30" number="10" from="A0B0" to="B0C0" '
    'departSpeed="max"/>\n'
)
NOBODY = '  <vehicle id="late" type="car" depart="1000"><route edges="A0B0 B0C0"/></vehicle>\n'


def trajectory_table(run: Path):
    import pyarrow.parquet as pq

    return pq.read_table(run / "trajectories.parquet")


@pytest.mark.sumo
def test_a_network_that_empties_before_the_end_has_its_metrics(tmp_path):
    """Metrics over the time cars were present: the empty steps at the end are not rows
    (SUMO's FCD writes them without a vehicle), and nothing fails."""
    cfg = road_config(tmp_path / "mine", EARLY)
    out = tmp_path / "run"
    r = cli("run", cfg, "--penetration", "0.5", "--set", "metrics.warmup_s=10", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "metrics not computed" not in r.stderr
    info, reason = verify_run(out)
    assert reason is None and info["ended_by"] == "duration"
    table = trajectory_table(out)
    assert table.num_rows == info["trajectory_rows"] > 0
    assert table["veh_id"].null_count == table["lane"].null_count == 0
    assert max(table["t_s"].to_pylist()) < 90.0  # the last car left well before the end
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["vehicles"] == 10 and metrics["mean_speed_mps"] > 5.0
    assert metrics["travel_time_s"] > 0 and not metrics["warnings"]

    # a run recorded before the empty steps were left out holds them as rows of nulls
    import pyarrow as pa
    import pyarrow.parquet as pq

    from hsc_cosim.metrics.open_road import network_metrics

    empty = pa.table(
        {
            name: pa.nulls(5, col.type)
            for name, col in zip(table.column_names, table.columns, strict=True)
        }
        | {"t_s": pa.array([95.0, 95.1, 95.2, 95.3, 95.4]), "is_ego": pa.array([False] * 5)}
    )
    pq.write_table(
        pa.concat_tables([table, empty.select(table.column_names)]), out / "trajectories.parquet"
    )
    again = network_metrics(out, info)
    assert again["vehicles"] == 10 and again["mean_speed_mps"] == metrics["mean_speed_mps"]


@pytest.mark.sumo
def test_a_session_without_any_vehicle_fails_with_its_reason(tmp_path):
    """No vehicle ever in the network: the metrics are undefined, so the session fails
    (one line, exit 1) and run.json says why; what was recorded is kept and listed."""
    cfg = road_config(tmp_path / "mine", NOBODY, end_s=50.0)
    out = tmp_path / "run"
    r = cli("run", cfg, "--out", out)
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("hsc-cosim")]
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "no vehicle was in the network during the session" in lines[0], lines
    info = json.loads((out / "run.json").read_text())
    assert info["ended_by"] == "error" and info["recording_ended_by"] == "duration"
    assert "no vehicle was in the network" in info["error"]
    assert {"trajectories.parquet", "tripinfo.xml", "sumo/sumo.log"} <= set(info["files"])
    assert trajectory_table(out).num_rows == 0
    info, reason = verify_run(out)
    assert reason is not None and "no vehicle" in reason


def test_a_session_whose_metrics_fail_ends_by_error(tmp_path):
    """A complete session whose metrics raise is not complete: ended_by error, the reason
    in run.json, the files kept; a partial run's metrics that fail stay a warning."""
    from hsc_cosim.session.record import SessionError, finish_run

    def broken(out: Path, info: dict) -> dict:
        raise IndexError("arrays used as indices must be of integer (or boolean) type")

    (tmp_path / "trajectories.parquet").write_bytes(b"rows")
    info: dict = {"kind": "sumocfg"}
    with pytest.raises(SessionError, match="metrics not computed: IndexError"):
        finish_run(tmp_path, info, ["trajectories.parquet"], "duration", None, broken)
    written = json.loads((tmp_path / "run.json").read_text())
    assert written["ended_by"] == "error" and "IndexError" in written["error"]
    assert "trajectories.parquet" in written["files"] and "metrics.json" in written["files"]
    assert "IndexError" in verify_run(tmp_path)[1]

    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "trajectories.parquet").write_bytes(b"rows")
    with pytest.raises(KeyboardInterrupt):
        finish_run(partial, {}, ["trajectories.parquet"], "duration", KeyboardInterrupt(), broken)
    written = json.loads((partial / "run.json").read_text())
    assert written["ended_by"] == "interrupted" and "IndexError" not in written["error"]
    metrics = json.loads((partial / "metrics.json").read_text())
    assert "metrics not computed: IndexError" in metrics["warnings"][0]


def test_a_session_error_crosses_a_process_boundary():
    """A SessionError pickles with its run directory: a worker's failed session reaches
    its parent as itself, not as the pool's unpickling TypeError."""
    import pickle

    from hsc_cosim.session.record import SessionError

    back = pickle.loads(pickle.dumps(SessionError("SumoError: SUMO stopped", Path("/r/run"))))
    assert isinstance(back, SessionError)
    assert str(back) == "SumoError: SUMO stopped" and back.out_dir == Path("/r/run")


@pytest.mark.sumo
def test_a_study_counts_a_session_without_metrics_failed(tmp_path, capsys):
    cfg = road_config(tmp_path / "mine", NOBODY, end_s=30.0)
    out = tmp_path / "study"
    main(["study", str(cfg), "--penetrations", "0,1", "--out", str(out)])
    # 0, and 1 in three conditions
    assert "0/4 sessions complete, 4 failed" in capsys.readouterr().out
    import pandas as pd

    sessions = pd.read_csv(out / "sessions.csv")
    assert (sessions["status"] == "failed").all()
    assert sessions["reason"].str.contains("no vehicle was in the network").all()


# ---- the manifest: the network, and only regular files inside the run --------------------


@pytest.fixture(scope="module")
def config_run(tmp_path_factory) -> Path:
    """A session on a configuration's network whose demand ends early (not to be edited:
    copy it first)."""
    base = tmp_path_factory.mktemp("config_run")
    cfg = road_config(base / "mine", EARLY)
    out = base / "run"
    assert (
        main(
            [
                "run",
                str(cfg),
                "--penetration",
                "0.5",
                "--set",
                "metrics.warmup_s=10",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


@pytest.mark.sumo
def test_a_configurations_run_replays_headless_and_in_sumo_gui(config_run, xvfb):
    """The network the configuration names (outside the run: its SHA-256 in run.json's
    inputs) is the replay's; edited since, it is refused."""
    listing = sorted(p.relative_to(config_run) for p in config_run.rglob("*"))
    r = cli("replay", config_run)
    assert r.returncode == 0 and "within 0 m" in r.stdout, r.stderr
    info = json.loads((config_run / "run.json").read_text())
    net = Path(info["network"])
    assert net.is_absolute() and info["inputs"][str(net)]
    steps = int(r.stdout.split()[1])
    period_s = info["recording"]["period_s"]  # the recorded period: every second
    assert period_s == 1.0 and 20 < steps * period_s < 90  # the cars' time, not the empty end
    r = cli(
        "replay",
        config_run,
        "--gui",
        "--speed",
        "50",
        timeout=300,
        env={**os.environ, "DISPLAY": xvfb},
    )
    assert r.returncode == 0 and f"replayed {steps} steps" in r.stdout, r.stderr
    assert sorted(p.relative_to(config_run) for p in config_run.rglob("*")) == listing
    original = net.read_bytes()
    try:
        net.write_bytes(original + b"<!-- edited -->\n")
        r = cli("replay", config_run)
        assert r.returncode == 2 and "not the network" in r.stderr, r.stderr
    finally:
        net.write_bytes(original)


@pytest.mark.sumo
def test_a_rings_network_is_in_its_manifest(tmp_path):
    """Another network copied over the run's is caught before the replay."""
    run = tmp_path / "ring"
    assert (
        main(
            ["run", str(RING_YAML), "--condition", "manual", "--duration", "10", "--out", str(run)]
        )
        == 0
    )
    other = tmp_path / "other"
    assert (
        main(
            [
                "run",
                str(RING_YAML),
                "--condition",
                "manual",
                "--duration",
                "10",
                "--set",
                "network.radius_m=50",
                "--out",
                str(other),
            ]
        )
        == 0
    )
    (run / "sumo" / "ring.net.xml").write_bytes((other / "sumo" / "ring.net.xml").read_bytes())
    r = cli("replay", run)  # claimed "every car within 0 m" before
    assert r.returncode == 2 and "ring.net.xml: does not match run.json" in r.stderr, r.stderr
    info = json.loads((run / "run.json").read_text())
    assert info["network"] == "sumo/ring.net.xml" in info["files"]


@pytest.mark.sumo
@pytest.mark.parametrize(
    "name", ["/dev/zero", "../../../../../../../../etc/hostname", "sumo/link.xml", "sumo"]
)
def test_only_regular_files_inside_the_run_are_read(config_run, tmp_path, name):
    """A tampered run.json never makes verification read outside its run, nor wait on an
    endless file; the refusal names the entry."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(config_run, run)
    (run / "sumo" / "link.xml").symlink_to(run / "tripinfo.xml")
    info = json.loads((run / "run.json").read_text())
    info["files"][name] = {"bytes": 0, "sha256": "0" * 64}
    (run / "run.json").write_text(json.dumps(info))
    _, reason = verify_run(run)
    assert reason is not None and f"lists {name!r}" in reason, reason
    assert "only regular files inside the run directory" in reason


@pytest.mark.sumo
def test_analyze_never_waits_on_a_listed_device(tmp_path):
    cfg = road_config(tmp_path / "mine", EARLY, end_s=60.0)
    study = tmp_path / "study"
    assert (
        main(
            [
                "study",
                str(cfg),
                "--penetrations",
                "0,1",
                "--conditions",
                "automated",
                "--set",
                "metrics.warmup_s=10",
                "--out",
                str(study),
            ]
        )
        == 0
    )
    run = next((study / "runs").iterdir())
    info = json.loads((run / "run.json").read_text())
    info["files"]["/dev/zero"] = {"bytes": 0, "sha256": "0" * 64}
    (run / "run.json").write_text(json.dumps(info))
    r = cli("analyze", study, timeout=300)  # hashed /dev/zero for ever before
    assert r.returncode == 0, r.stderr
    report = (study / "report.md").read_text()
    assert "1 sessions complete, 1 failed" in report
    assert f"{run.name}: {run}/run.json: lists '/dev/zero', a name outside" in report


# ---- the step listener: added once, detached by close, one writer a directory --------------


def _listener_run(
    cfg: Path, out: Path, steps: int, between=None, extra=(), before: int = 0, **settings
):
    """``steps`` of a script's own libsumo loop with the equipped cars attached after
    ``before`` steps of its own; ``between(cars, k)`` after every step (the script's own
    code); ``settings`` as ``--set`` takes them."""
    import libsumo

    from hsc_cosim.session.listener import EquippedCars

    libsumo.start(["sumo", "-c", str(cfg), "--no-step-log", "true", *extra])
    try:
        for _ in range(before):
            libsumo.simulationStep()
        settings = {"penetration": 1.0, "metrics.warmup_s": 0.0, **settings}
        cars = EquippedCars(cfg, out, settings)
        libsumo.addStepListener(cars)
        for k in range(steps):
            libsumo.simulationStep()
            if between is not None:
                between(cars, k)
        return cars, cars.close()
    finally:
        libsumo.close()


@pytest.mark.sumo
def test_a_car_without_a_row_keeps_its_group(tmp_path):
    """Recorded every second, an equipped car that stays 0.8 s (10 m before its route's
    end) has no trajectory row: ``run.json`` lists it, and its trip counts as equipped."""
    from hsc_cosim import api

    routes = (
        '  <vehicle id="long" type="car" depart="0" departSpeed="max">'
        '<route edges="A0B0 B0C0"/></vehicle>\n'
        '  <vehicle id="short" type="car" depart="10.2" departPos="-10" departSpeed="max">'
        '<route edges="B0C0"/></vehicle>\n'
    )
    cfg = road_config(tmp_path / "mine", routes, 60.0)
    for recording, unrecorded in (("default", ["short"]), ("all", [])):
        settings = {"penetration": 1.0, "metrics.warmup_s": 0.0, "output.recording": recording}
        r = api.run(cfg, None, tmp_path / recording, settings)
        assert r.run_info["equipped_unrecorded"] == unrecorded
        m = r.metrics
        assert m["plain_travel_time_s"] is None  # both trips are the equipped cars'
        assert m["equipped_travel_time_s"] == m["travel_time_s"] < 30.0  # 42.7 s and 0.8 s


@pytest.mark.sumo
def test_a_step_listener_attached_mid_run_counts_the_cars_already_there(tmp_path):
    """Attached after 10 s of the script's own steps, recorded every second, the listener
    counts the cars it found as a full recording does (the cars it saw)."""
    cfg = road_config(tmp_path / "mine", EARLY)
    got = {
        rec: _listener_run(cfg, tmp_path / rec, 200, before=100, **{"output.recording": rec})
        for rec in ("default", "all")
    }
    seen = trajectory_table(tmp_path / "all").to_pandas()["veh_id"].nunique()
    assert got["default"][1]["vehicles"] == got["all"][1]["vehicles"] == seen
    first = trajectory_table(tmp_path / "default").to_pandas()
    assert first["t_s"].min() == pytest.approx(10.1)  # the state at 10 s, read a step later
    late = ("--begin", "00:00:05.5")  # SUMO's own spelling of a time: the FCD device's begin
    _listener_run(cfg, tmp_path / "late", 100, extra=late, **{"output.recording": "default"})
    t_s = np.unique(trajectory_table(tmp_path / "late").to_pandas()["t_s"])
    assert len(t_s) >= 8 and np.round(t_s - 5.6, 6) % 1 == pytest.approx(0)  # 5.5 s + k s


@pytest.mark.sumo
def test_a_step_listener_added_twice_is_refused(tmp_path):
    """Added twice it would drive every car twice a step and record every row twice."""
    import libsumo

    cfg = road_config(tmp_path / "mine", EARLY)
    refused = []

    def add_again(cars, k: int) -> None:
        if k == 10:
            with pytest.raises(RuntimeError, match="already added") as err:
                libsumo.addStepListener(cars)
            refused.append(str(err.value))

    cars, _ = _listener_run(cfg, tmp_path / "run", 200, add_again)
    assert refused and str(tmp_path / "run") in refused[0]
    table = trajectory_table(tmp_path / "run").to_pandas()
    assert not table.duplicated(["t_s", "veh_id"]).any()
    assert cars.k == 200 and table["t_s"].nunique() == 20  # 20 s, recorded every second
    with pytest.raises(RuntimeError, match="closed"):  # removed, closed: not added again
        libsumo.addStepListener(cars)


@pytest.mark.sumo
def test_closing_a_step_listener_mid_run_detaches_it_and_frees_its_cars(tmp_path):
    """``close()`` mid-run: SUMO no longer calls the listener, and every equipped car is
    SUMO's again (its default speed mode 31, its own speed)."""
    import libsumo

    cfg = road_config(tmp_path / "mine", EARLY)
    seen: dict[str, object] = {}

    def close_at(cars, k: int) -> None:
        if k == 150:
            equipped = sorted(cars.fleet.ids)
            seen["modes_before"] = {libsumo.vehicle.getSpeedMode(v) for v in equipped}
            seen["metrics"] = cars.close()
            seen["steps"] = cars.k
            seen["modes_after"] = {libsumo.vehicle.getSpeedMode(v) for v in equipped}
            seen["cars"] = equipped
        elif k == 300:
            seen["steps_later"] = cars.k
            with warnings.catch_warnings():  # traci warns of a listener it does not hold
                warnings.simplefilter("ignore")
                seen["still_added"] = libsumo.removeStepListener(cars.getID())

    _, again = _listener_run(cfg, tmp_path / "run", 301, close_at)
    assert seen["cars"] and seen["modes_before"] == {SPEED_MODE_RULES}  # ours: SUMO's rules
    assert seen["modes_after"] == {31}
    assert seen["steps_later"] == seen["steps"] == 151  # never called again
    assert seen["still_added"] is False  # SUMO's step manager dropped it
    assert again == {} and seen["metrics"]["vehicles"] > 0
    info, reason = verify_run(tmp_path / "run")
    assert reason is None and info["ended_by"] == "script_end"
    assert trajectory_table(tmp_path / "run")["t_s"].to_numpy().max() < 15.2 + 1e-6


@pytest.mark.sumo
def test_two_step_listeners_never_share_a_run_directory(tmp_path):
    import libsumo

    from hsc_cosim.session.listener import EquippedCars
    from hsc_cosim.storage.rundir import DirectoryError

    cfg = road_config(tmp_path / "mine", EARLY)
    out = tmp_path / "run"
    libsumo.start(["sumo", "-c", str(cfg), "--no-step-log", "true"])
    try:
        first = EquippedCars(cfg, out, {"penetration": 1.0})
        with pytest.raises(DirectoryError, match="already writing this run"):
            EquippedCars(cfg, out, {"penetration": 1.0}, force=True)
        libsumo.addStepListener(first)
        for _ in range(20):
            libsumo.simulationStep()
        first.close()
    finally:
        libsumo.close()
    assert json.loads((out / "run.json").read_text())["ended_by"] == "script_end"
