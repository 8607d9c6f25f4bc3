"""Open-road studies of a SUMO configuration: a controller grid's one 0 % baseline and its
values never pooled, the report's title, tables and warnings, undefined metrics, failed
sessions and the expectations over them, a grid of configurations that resumes, and the
bounds of every metric's interval; with the real SUMO where marked."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.studies.plan import open_road_sessions, with_grid
from tests.sumo.test_staging import make_user_folder

sumo = pytest.mark.sumo


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A user's folder with two runnable configurations and one whose route SUMO refuses
    (a session of it fails as it starts)."""
    f = make_user_folder(tmp_path_factory.mktemp("cfg"))
    text = (f / "my.sumocfg").read_text()
    (f / "other.sumocfg").write_text(text)
    routes = (f / "net" / "demand.rou.xml").read_text()
    assert 'edges="in out-AddedOnRampEdge out"' in routes
    (f / "net" / "bad.rou.xml").write_text(
        routes.replace('edges="in out-AddedOnRampEdge out"', 'edges="in nowhere out"')
    )
    (f / "bad.sumocfg").write_text(text.replace("net/demand.rou.xml", "net/bad.rou.xml"))
    return f


def test_a_grid_of_controller_keys_runs_zero_percent_once():
    todo = with_grid(
        open_road_sessions([0.0, 0.2], ["automated"]),
        {"controller.u_mps": [20, 30], "traffic.tau_s": [1.0, 1.2]},
    )
    assert [s.name for s in todo] == [
        "p0-automated-traffic.tau_s=1",
        "p0.2-automated-controller.u_mps=20-traffic.tau_s=1",
        "p0-automated-traffic.tau_s=1.2",
        "p0.2-automated-controller.u_mps=20-traffic.tau_s=1.2",
        "p0.2-automated-controller.u_mps=30-traffic.tau_s=1",
        "p0.2-automated-controller.u_mps=30-traffic.tau_s=1.2",
    ]
    assert [s.participant for s in todo] == [1, 2, 3, 4, 5, 6]


@sumo
def test_a_controller_grid_shares_its_baseline_and_never_pools_its_values(folder, tmp_path):
    """A grid of a controller key: 0 % once (nobody is equipped), each value a line of
    its own, paired with the one baseline; the report names the configuration."""
    out = tmp_path / "study"
    assert (
        main(
            [
                "study",
                str(folder / "my.sumocfg"),
                "--conditions",
                "automated",
                "--penetrations",
                "0,0.2",
                "--grid",
                "controller.kind=follower_stopper,pi_saturation",
                "--duration",
                "70",
                "--set",
                "metrics.warmup_s=5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    runs = sorted(p.name for p in (out / "runs").iterdir())
    kinds = ("follower_stopper", "pi_saturation")
    assert runs == ["p0-automated", *(f"p0.2-automated-controller.kind={k}" for k in kinds)]
    metrics = pd.read_csv(out / "metrics.csv").set_index("session")
    assert (metrics["status"] == "ok").all()
    assert list(metrics["seed"]) == [1, 1, 1]  # the scenario's seed, as the sessions ran
    assert pd.isna(metrics.loc["p0-automated", "controller.kind"])
    # as each one ran (a bare configuration's default: the PI with saturation)
    assert list(metrics["controller"]) == ["pi_saturation", *kinds]
    summary = pd.read_csv(out / "summary.csv")
    std = summary[summary["metric"] == "speed_std_mps"].set_index(
        ["controller.kind", "penetration"]
    )
    assert list(std["n"]) == [1, 1, 1, 1]  # one session per row: never two values pooled
    base = metrics.loc["p0-automated", "speed_std_mps"]
    for k in kinds:
        mine = metrics.loc[f"p0.2-automated-controller.kind={k}", "speed_std_mps"]
        assert std.loc[(k, 0.2), "mean"] == pytest.approx(mine)
        assert std.loc[(k, 0.0), "mean"] == pytest.approx(base)  # the one baseline
        assert std.loc[(k, 0.2), "change"] == pytest.approx(mine / base - 1)
    assert std.loc[(kinds[0], 0.2), "mean"] != std.loc[(kinds[1], 0.2), "mean"]
    report = (out / "report.md").read_text()
    assert report.startswith("# Configuration study study (`my.sumocfg`): 2 rates")
    assert "Highway study" not in report
    change = report.split("## Change against 0 %", 1)[1].split("##", 1)[0]
    assert "travel time of completed trips [s]" in change
    assert "time loss per completed trip [s]" in change
    assert "| follower_stopper | automated | follower_stopper | 20 | 1 |" in change
    assert "| pi_saturation | automated | pi_saturation | 20 | 1 |" in change
    assert "arrived before the session's end" in report  # travel time: completed trips only
    assert "<title>Configuration study study" in (out / "report.html").read_text()


@pytest.mark.parametrize(
    "metric", ["time_loss_s", "travel_time_s", "co2_g_per_km", "teleports", "equipped_time_loss_s"]
)
def test_an_interval_keeps_to_its_metrics_bounds(metric):
    from hsc_cosim.analysis.stats import mean_ci

    lo, hi = mean_ci(np.array([0.0, 0.0, 0.0, 47.8]), metric=metric)  # t interval: -26 to 50
    assert lo == 0.0 and hi > 40


def test_only_gaps_are_unbounded_metrics():
    from hsc_cosim.metrics.registry import METRICS, UNBOUNDED

    unbounded = {m.key for m in METRICS if m.bounds == UNBOUNDED}
    assert unbounded == {"ego_mean_gap_m", "min_gap_after_failure_m"}  # below 0 in contact


@sumo
def test_no_analysis_window_leaves_every_metric_undefined(folder, tmp_path, capsys):
    out = tmp_path / "study"
    code = main(
        [
            "study",
            str(folder / "my.sumocfg"),
            "--conditions",
            "automated",
            "--penetrations",
            "0,0.2",
            "--duration",
            "5",
            "--set",
            "metrics.warmup_s=5",
            "--expect",
            "0.2:speed_std_mps>=0",
            "--out",
            str(out),
        ]
    )
    stdout = capsys.readouterr().out
    assert code == 1, stdout
    assert "expect 0.2:speed_std_mps>=0: undefined in all 1 complete sessions" in stdout
    metrics = pd.read_csv(out / "metrics.csv")
    assert (metrics["status"] == "ok").all()
    for key in ("speed_std_mps", "mean_speed_mps", "stop_and_go_share", "collisions"):
        assert metrics[key].isna().all(), key
    report = (out / "report.md").read_text()
    assert "**Warnings**" in report and "no analysis window" in report
    assert "## Change against 0 %" not in report  # nothing measured: no change either


@sumo
def test_a_failed_session_fails_the_study_which_resumes_and_finishes(folder, tmp_path, capsys):
    """A grid of three configurations, one of which SUMO cannot start: the study exits 1,
    its group's expectations fail; a resume skips the two complete ones (a grid over
    configurations); an edited configuration makes another study, said in one line."""
    args = [
        "study",
        str(folder / "my.sumocfg"),
        "--conditions",
        "automated",
        "--penetrations",
        "0.2",
        "--grid",
        "sumocfg=my.sumocfg,other.sumocfg,bad.sumocfg",
        "--duration",
        "20",
        "--set",
        "metrics.warmup_s=5",
        "--expect",
        "automated:vehicles>=1",
        "--expect",
        "automated:equipped_mean_speed_mps>0",
        "--junit",
        str(tmp_path / "junit.xml"),
        "--out",
        str(tmp_path / "study"),
    ]
    assert main(args) == 1
    captured = capsys.readouterr()
    lines = [ln for ln in captured.out.splitlines() if ln.startswith("expect ")]
    assert len(lines) == 2 and all(ln.endswith("FAILED") for ln in lines), lines
    assert all("1 of the group's 3 sessions failed" in ln for ln in lines)
    assert "1 of 3 sessions failed" in captured.err and "--resume" in captured.err
    suite = ET.parse(tmp_path / "junit.xml").getroot()
    assert suite.get("tests") == "2" and suite.get("failures") == "2"
    table = pd.read_csv(tmp_path / "study" / "sessions.csv").set_index("session")
    reason = table.loc["p0.2-automated-sumocfg=bad.sumocfg", "reason"]
    assert "'nowhere'" in reason and "\n" not in reason

    assert main([*args, "--resume"]) == 1  # the bad configuration fails again
    capsys.readouterr()
    table = pd.read_csv(tmp_path / "study" / "sessions.csv").set_index("session")
    assert table.loc["p0.2-automated-sumocfg=my.sumocfg", "status"] == "skipped"
    assert table.loc["p0.2-automated-sumocfg=other.sumocfg", "status"] == "skipped"
    metrics = pd.read_csv(tmp_path / "study" / "metrics.csv").set_index("session")
    assert metrics.loc["p0.2-automated-sumocfg=other.sumocfg", "status"] == "ok"
    assert ET.parse(tmp_path / "junit.xml").getroot().get("failures") == "2"  # replaced

    other = folder / "other.sumocfg"
    text = other.read_text()
    try:
        other.write_text(text + "<!-- edited -->\n")
        assert main([*args, "--resume"]) == 2
    finally:
        other.write_text(text)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another study: inputs." in err[0] and "other.sumocfg" in err[0]
    assert "items" not in err[0] and "..." in err[0], err  # two digests told apart


@sumo
@pytest.mark.parametrize("flag", ["--penetrations", "--traffic-seeds", "--controllers"])
def test_an_empty_study_axis_is_refused(folder, tmp_path, capsys, flag):
    out = tmp_path / "study"
    assert (
        main(["study", str(folder / "my.sumocfg"), flag, "", "--duration", "5", "--out", str(out)])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0] and not out.exists()
