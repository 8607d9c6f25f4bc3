"""``output.keep: metrics``: a run keeps its metrics and run record only, the metrics those
of a full recording, and what needs the trajectories says it has none."""

import json

import pytest

from hsc_cosim import api
from hsc_cosim.cli import main
from hsc_cosim.scenario.load import load_scenario, parse_set
from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.session.open_road import run_open_road_session
from hsc_cosim.session.ring import run_session
from hsc_cosim.storage.rundir import NotKeptError, verify_run
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo

SHORT = ("duration_s=150", "failure.time_s=100")  # past the transient, the failure inside


def on_disk(run) -> set[str]:
    return {p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def ring_pairs(tmp_path_factory) -> dict[str, tuple]:
    """Each of the ring's conditions run twice, keeping all and keeping the metrics only."""
    out = tmp_path_factory.mktemp("keep")
    pairs = {}
    for condition in ("idm", "manual", "haptic", "automated"):
        runs = []
        for keep in ("all", "metrics"):
            scn = load_scenario(RING_YAML, *(parse_set(s) for s in (*SHORT, f"output.keep={keep}")))
            runs.append(run_session(scn, condition, out / f"{condition}-{keep}"))
        pairs[condition] = tuple(runs)
    return pairs


@pytest.mark.parametrize("condition", ["idm", "manual", "haptic", "automated"])
def test_a_metrics_only_run_has_the_metrics_of_a_full_one(ring_pairs, condition):
    full, cheap = ring_pairs[condition]
    assert (cheap.out_dir / "metrics.json").read_bytes() == (
        full.out_dir / "metrics.json"
    ).read_bytes()
    assert on_disk(cheap.out_dir) == {".lock", "run.json", "metrics.json", "sumo/sumo.log"}
    info = json.loads((cheap.out_dir / "run.json").read_text())
    assert info["kept"] == "metrics" and info["scenario"]["output"]["keep"] == "metrics"
    assert set(info["files"]) == {"metrics.json", "sumo/sumo.log"}
    # what the metrics were computed from: the very files of the full recording
    gone = info["discarded"]
    assert set(gone) == {"trajectories.parquet", "ego.parquet", "sumo/ring.net.xml"}
    full_info = json.loads((full.out_dir / "run.json").read_text())
    assert full_info["kept"] == "all" and "discarded" not in full_info
    assert all(gone[name] == full_info["files"][name] for name in gone)
    assert verify_run(cheap.out_dir)[1] is None  # a complete run, hashes checked


def test_what_needs_the_trajectories_says_the_run_has_none(ring_pairs, capsys):
    full, cheap = ring_pairs["automated"]
    assert main(["replay", str(cheap.out_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "has no trajectories" in err and "output.keep" in err
    with pytest.raises(NotKeptError, match="has no trajectories"):
        api.run_metrics(cheap.out_dir)
    assert api.run_metrics(full.out_dir) == json.loads((full.out_dir / "metrics.json").read_text())


def test_a_run_that_claims_its_tables_it_removed_is_not_complete(ring_pairs, tmp_path):
    import shutil

    _, cheap = ring_pairs["idm"]
    run = tmp_path / "run"
    shutil.copytree(cheap.out_dir, run)
    info = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps(info | {"kept": "all"}))
    assert "lists no trajectories file" in verify_run(run)[1]
    (run / "run.json").write_text(json.dumps(info | {"kept": "some"}))
    assert "kept 'some'" in verify_run(run)[1]


def test_an_incomplete_run_keeps_what_it_recorded(tmp_path):
    import threading

    from hsc_cosim.session import run as run_any

    stop = threading.Event()  # set 20 s in: the session ends interrupted, not complete
    scn = load_scenario(RING_YAML, *(parse_set(s) for s in (*SHORT, "output.keep=metrics")))
    result = run_any(
        scn, tmp_path / "run", stop=stop, progress=lambda t, end: t >= 20 and stop.set()
    )
    assert result.run_info["ended_by"] == "interrupted" and result.run_info["kept"] == "all"
    assert {"trajectories.parquet", "ego.parquet"} <= on_disk(result.out_dir)


def test_a_highway_run_keeps_its_metrics_only(tmp_path):
    runs = {}
    for keep in ("all", "metrics"):
        scn = HighwayScenario(
            duration_s=150.0,
            penetration=0.1,
            network={"length_m": 2000.0, "ramp_at_m": 800.0},
            jam_trigger={"time_s": 60.0, "position_m": 1500.0},
            output={"keep": keep},
        )
        runs[keep] = run_open_road_session(scn, tmp_path / keep)
    full, cheap = runs["all"].out_dir, runs["metrics"].out_dir
    assert (cheap / "metrics.json").read_bytes() == (full / "metrics.json").read_bytes()
    assert "trajectories.parquet" in on_disk(full)
    assert on_disk(cheap) == {".lock", "run.json", "metrics.json", "sumo/sumo.log"}
    info = json.loads((cheap / "run.json").read_text())
    assert info["kept"] == "metrics" and "trajectories.parquet" in info["discarded"]
    assert verify_run(cheap)[1] is None
    with pytest.raises(NotKeptError, match="has no trajectories"):
        api.run_metrics(cheap)


def test_a_persons_drive_is_never_discarded(tmp_path):
    """A session on a live pedal (a person) refuses output.keep: metrics before anything
    runs: what a person did is kept whole."""
    from hsc_cosim.models.pedal_sources import ConstantPedals
    from hsc_cosim.scenario.schema import ScenarioError

    class Person(ConstantPedals):
        kind = "live"

    scn = load_scenario(RING_YAML, parse_set("output.keep=metrics"), parse_set("duration_s=20"))
    with pytest.raises(ScenarioError, match="a person's drive"):
        run_session(scn, "manual", tmp_path / "live", pedal_input=Person())
    assert not (tmp_path / "live").exists()
    done = run_session(scn, "manual", tmp_path / "trace", pedal_input=ConstantPedals(0.2, 0.0))
    assert done.run_info["kept"] == "metrics"  # a machine's input: its metrics are enough
