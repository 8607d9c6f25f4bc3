"""The study runner with real SUMO: parallel sessions, failures, resume, Dask, analysis."""

import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.study import is_complete, run_study

from .conftest import RING_YAML
from .study_helpers import crash_participant_2


@pytest.fixture(scope="module")
def short(ring_scenario):
    return ring_scenario.model_copy(update={"duration_s": 20.0})


def test_failing_session_does_not_stop_the_study(short, tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "02-manual").write_text("not a directory")  # this session cannot run
    table = run_study(short, tmp_path, participants=3, conditions=("manual",), workers=2)
    status = dict(zip(table["session"], table["status"], strict=True))
    assert status == {"01-manual": "ok", "02-manual": "failed", "03-manual": "ok"}
    reason = table.set_index("session").loc["02-manual", "reason"]
    assert "Error" in reason
    assert (tmp_path / "sessions.csv").exists()


def test_a_dying_worker_fails_only_its_session(short, tmp_path):
    table = run_study(short, tmp_path, 3, ("manual",), workers=2, job=crash_participant_2)
    status = dict(zip(table["participant"], table["status"], strict=True))
    assert status == {1: "ok", 2: "failed", 3: "ok"}
    assert "died" in table.set_index("participant").loc[2, "reason"]
    assert is_complete(tmp_path / "runs" / "01-manual")
    assert is_complete(tmp_path / "runs" / "03-manual")


def test_resume_after_an_interrupted_study(short, tmp_path):
    first = run_study(short, tmp_path, 2, ("manual", "haptic"), workers=2)
    assert (first["status"] == "ok").all()
    # interrupt a session: a run directory without run.json is incomplete
    broken = tmp_path / "runs" / "02-haptic"
    mtimes = {p.name: (p / "run.json").stat().st_mtime_ns for p in (tmp_path / "runs").iterdir()}
    (broken / "run.json").unlink()
    assert not is_complete(broken)
    again = run_study(short, tmp_path, 2, ("manual", "haptic"), workers=2, resume=True)
    status = dict(zip(again["session"], again["status"], strict=True))
    assert status == {"01-manual": "skipped", "01-haptic": "skipped", "02-manual": "skipped",
                      "02-haptic": "ok"}  # fmt: skip
    assert is_complete(broken)
    for name in ("01-manual", "01-haptic", "02-manual"):
        assert (tmp_path / "runs" / name / "run.json").stat().st_mtime_ns == mtimes[name]


def test_dask_local_cluster(short, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        table = run_study(short, tmp_path, 2, ("manual",), scheduler=cluster.scheduler_address)
    assert (table["status"] == "ok").all() and len(table) == 2
    assert is_complete(tmp_path / "runs" / "02-manual")


def test_study_cli_writes_the_report(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["study", str(RING_YAML), "--participants", "2", "--duration", "90", "--out", str(out)]
    assert main(args) == 0
    assert "report:" in capsys.readouterr().out
    for name in ("sessions.csv", "metrics.csv", "stats.csv", "report.md"):
        assert (out / name).is_file(), name
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(figures) == 6
    metrics = pd.read_csv(out / "metrics.csv")
    assert len(metrics) == 6 and set(metrics["condition"]) == {"manual", "haptic", "automated"}
    report = (out / "report.md").read_text()
    assert "paper" in report and "figures/time_space.png" in report
    # analyze rebuilds everything from the exported runs (metrics recomputed without SUMO)
    (out / "metrics.csv").unlink()
    assert main(["analyze", str(out)]) == 0
    again = pd.read_csv(out / "metrics.csv")
    pd.testing.assert_series_equal(again["platoon_speed_std_mps"], metrics["platoon_speed_std_mps"])


def test_study_cli_bad_input(tmp_path, capsys):
    assert main(["study", str(RING_YAML), "--conditions", "manual,bogus"]) == 2
    assert main(["study", str(RING_YAML), "--participants", "0"]) == 2
    assert main(["analyze", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("hsc-cosim: error:") for e in err)
