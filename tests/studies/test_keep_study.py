"""A study that keeps its sessions' metrics only (``--keep metrics``): the predictive check
over populations and a grid without trajectories, resumed, never mixed with full runs."""

import json

import pandas as pd
import pytest

from hsc_cosim.cli import main
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo

SHORT = ["--set", "duration_s=150", "--set", "failure.time_s=100", "--conditions", "idm,haptic"]


def tables(out) -> list[str]:
    return sorted(p.name for p in out.rglob("runs/*/*") if p.suffix in (".parquet", ".csv"))


def test_a_predictive_check_keeps_no_trajectories_and_resumes(tmp_path, capsys):
    out = tmp_path / "check"
    args = ["study", str(RING_YAML), "--participants", "2", "--population-seeds", "3-4"]
    args += [*SHORT, "--keep", "metrics", "--out", str(out)]
    assert main(args) == 0
    assert tables(out) == []  # no run kept a table
    for pop in ("pop3", "pop4"):
        metrics = pd.read_csv(out / pop / "metrics.csv")
        assert len(metrics) == 3 and (metrics["status"] == "ok").all()  # idm runs once
        run = json.loads((out / pop / "runs" / metrics["session"][0] / "run.json").read_text())
        assert run["kept"] == "metrics" and "trajectories.parquet" in run["discarded"]
        report = (out / pop / "report.md").read_text()
        assert "Figure time_space is not drawn: the sessions kept no trajectories" in report
    assert (out / "predictive.csv").exists()
    runs = sorted((out / "pop3" / "runs").glob("*/run.json"))
    before = [p.stat().st_mtime_ns for p in runs]
    assert main([*args, "--resume"]) == 0  # complete as they are: none run again
    assert [p.stat().st_mtime_ns for p in runs] == before
    capsys.readouterr()
    full = [a for a in args if a not in ("--keep", "metrics")]
    assert main([*full, "--resume"]) == 2  # full runs never mix with metrics-only ones
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "output.keep all (the study's: metrics)" in err
    assert [p.stat().st_mtime_ns for p in runs] == before
    assert main(["analyze", str(out)]) == 2  # nothing to recompute the metrics from
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "has no trajectories to recompute its metrics" in err
    assert (out / "predictive.csv").exists()  # the refusal removed nothing


def test_a_grid_keeps_its_metrics_only(tmp_path):
    out = tmp_path / "grid"
    args = ["study", str(RING_YAML), "--participants", "1", *SHORT, "--out", str(out)]
    args += ["--grid", "traffic.tau_s=1.0,1.2", "--set", "output.keep=metrics"]
    assert main(args) == 0
    metrics = pd.read_csv(out / "metrics.csv")
    assert len(metrics) == 4 and (metrics["status"] == "ok").all()
    assert sorted(metrics["traffic.tau_s"].unique()) == [1.0, 1.2]
    assert tables(out) == []
