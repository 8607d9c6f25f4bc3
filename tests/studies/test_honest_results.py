"""Results that never lie: what is read, named, interrupted, tested and reported
is what happened. Real SUMO, real processes, a real Dask scheduler."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.scenario.load import load_scenario, parse_set
from hsc_cosim.scenario.schema import ScenarioError
from hsc_cosim.storage.rundir import read_table, verify_run
from hsc_cosim.studies.plan import Session, open_road_sessions
from tests.conftest import RING_YAML

ROOT = RING_YAML.parents[1]
CLI = [sys.executable, "-m", "hsc_cosim.cli"]
# a session that runs until interrupted (a simulated day: sessions now run over 1000x real time):
# no failure, and a driver's own contact does not end it
LONG = ("--set", "failure.enabled=false", "--set", "collision_action=continue")
HIGHWAY = ROOT / "scenarios" / "highway.yaml"


def cli(*args: str, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


@pytest.mark.sumo
def test_only_the_files_the_manifest_lists_are_read(tmp_path):
    """A copied Parquet beside a CSV run is never taken for its data."""
    a, b = tmp_path / "a", tmp_path / "b"
    base = ["run", str(RING_YAML), "--condition", "manual", "--duration", "100"]
    assert main([*base, "--format", "csv", "--out", str(a)]) == 0
    assert main([*base, "--seed", "2", "--out", str(b)]) == 0
    for name in ("trajectories.parquet", "ego.parquet"):
        shutil.copy(b / name, a / name)
    from hsc_cosim.api import run_metrics

    mine = json.loads((a / "metrics.json").read_text())["platoon_speed_std_mps"]
    theirs = json.loads((b / "metrics.json").read_text())["platoon_speed_std_mps"]
    assert mine != theirs
    assert run_metrics(str(a))["platoon_speed_std_mps"] == pytest.approx(mine)
    assert len(read_table(str(a), "ego")) == len(pd.read_csv(a / "ego.csv"))  # a str path


@pytest.mark.sumo
def test_highway_inputs_of_metrics_are_in_the_manifest(tmp_path):
    out = tmp_path / "hw"
    assert (
        main(
            [
                "run",
                str(HIGHWAY),
                "--duration",
                "60",
                "--set",
                "metrics.warmup_s=10",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    info, reason = verify_run(out)
    assert reason is None and "sumo/sumo.log" in info["files"]
    metrics = json.loads((out / "metrics.json").read_text())
    # 60 s: nobody reaches the detector at 4.5 km: the flow is unknown, not zero
    assert metrics["flow_veh_per_h"] is None
    assert any("flow detector" in w for w in metrics["warnings"])
    (out / "sumo" / "sumo.log").write_text("")  # emptied: the run no longer verifies
    assert "sumo.log: does not match run.json" in verify_run(out)[1]


def test_rates_keep_their_names_and_sessions_their_numbers(capsys):
    a, b = Session(1, "automated", 0.1234567), Session(2, "automated", 0.1234568)
    assert a.name != b.name and a.name == "p0.1234567-automated"
    assert Session(1, "automated", 0.05).name == "p0.05-automated"
    from hsc_cosim.cli.study import _penetrations

    assert _penetrations("-0,0.1") == [0.0, 0.1] and str(_penetrations("-0")[0]) == "0.0"
    assert main(["study", str(HIGHWAY), "--penetrations", "0,-0"]) == 2
    assert "distinct" in capsys.readouterr().err
    todo = open_road_sessions([0, 0.05], ["automated"], None, [1, 2, 3])
    assert [s.participant for s in todo] == [1, 2, 3, 4, 5, 6]  # one number per session
    hw = load_scenario(HIGHWAY, parse_set("penetration=-0.0"))
    assert str(hw.penetration) == "0.0"


def _group_sigint_twice(cmd: list[str], first_s: float, gap_s: float) -> tuple[int, str]:
    p = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    time.sleep(first_s)
    os.killpg(p.pid, signal.SIGINT)
    time.sleep(gap_s)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=300)
    return p.returncode, err


@pytest.mark.sumo
def test_a_second_ctrl_c_never_loses_what_is_being_written(tmp_path):
    out = tmp_path / "D"
    rc, err = _group_sigint_twice(
        [
            *CLI,
            "run",
            str(RING_YAML),
            "--condition",
            "haptic",
            "--duration",
            "86400",
            *LONG,
            "--out",
            str(out),
        ],
        8.0,
        0.4,
    )
    assert rc == 130, err
    assert "the interrupt acts once it is written" in err
    info = json.loads((out / "run.json").read_text())
    assert info["ended_by"] == "interrupted" and info["steps"] > 1000
    assert {"trajectories.parquet", "ego.parquet", "metrics.json"} <= set(info["files"])
    assert len(read_table(out, "ego")) == info["steps"]


@pytest.mark.sumo
def test_a_study_given_two_ctrl_c_writes_its_sessions(tmp_path):
    out = tmp_path / "S"
    cmd = [
        *CLI,
        "study",
        str(RING_YAML),
        "--participants",
        "4",
        "--conditions",
        "manual",
        "--duration",
        "86400",
        *LONG,
        "--out",
        str(out),
    ]
    rc, err = _group_sigint_twice(cmd, 20.0, 0.5)
    assert rc == 130, err
    table = pd.read_csv(out / "sessions.csv", keep_default_na=False)
    ran = table[table["status"] == "interrupted"]
    for name in ran["session"]:
        run = out / "runs" / name
        if run.exists():  # it ran: what it recorded is there, and sessions.csv says why
            info = json.loads((run / "run.json").read_text())
            assert info["ended_by"] == "interrupted"
            if info["steps"]:  # it recorded steps before the interrupt: they are written
                assert "trajectories.parquet" in info["files"]
            assert "not started" not in table.set_index("session").loc[name, "reason"]
    assert (table["reason"] == "not started").sum() >= 1  # four sessions, two workers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path):
    """A Dask scheduler and one worker (processes of their own, the worker in another
    directory than the study's)."""
    port = _free_port()
    bin_dir = Path(sys.executable).parent
    sched = subprocess.Popen(
        [str(bin_dir / "dask"), "scheduler", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workdir = tmp_path / "worker-cwd"
    workdir.mkdir()
    worker = subprocess.Popen(
        [
            str(bin_dir / "dask"),
            "worker",
            f"tcp://127.0.0.1:{port}",
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-dashboard",
        ],
        cwd=workdir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    from distributed import Client

    deadline = time.time() + 60
    while True:
        try:
            with Client(f"tcp://127.0.0.1:{port}", timeout=5) as c:
                if c.scheduler_info()["workers"]:
                    break
        except OSError:
            pass
        assert time.time() < deadline, "the Dask cluster did not come up"
        time.sleep(0.5)
    yield f"tcp://127.0.0.1:{port}", sched, workdir
    for p in (worker, sched):
        p.kill()
        p.wait()


@pytest.mark.sumo
def test_dask_studies_write_where_they_mean_and_stop_on_ctrl_c(tmp_path, dask_cluster):
    address, sched, workdir = dask_cluster
    here = tmp_path / "here"
    here.mkdir()
    r = cli(
        "study",
        RING_YAML,
        "--participants",
        "1",
        "--duration",
        "30",
        "--out",
        "rel",
        "--scheduler",
        address,
        cwd=here,
    )
    assert r.returncode == 0 and "3/3 sessions complete, 0 failed" in r.stdout, r.stderr
    assert len(list((here / "rel" / "runs").iterdir())) == 3 and not (workdir / "rel").exists()
    # Ctrl-C: the running sessions end and write, the others never start, no lock is left
    p = subprocess.Popen(
        [
            *CLI,
            "study",
            str(RING_YAML),
            "--participants",
            "4",
            "--duration",
            "86400",
            *LONG,
            "--conditions",
            "manual",
            "--out",
            "int",
            "--scheduler",
            address,
        ],
        cwd=here,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(10)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "rerun with --resume" in err, err
    table = pd.read_csv(here / "int" / "sessions.csv", keep_default_na=False)
    assert set(table["status"]) <= {"interrupted", "ok"}
    again = cli(
        "study",
        RING_YAML,
        "--participants",
        "4",
        "--duration",
        "20",
        "--set",
        "failure.enabled=false",
        "--conditions",
        "manual",
        "--out",
        "int2",
        "--scheduler",
        address,
        cwd=here,
    )
    assert again.returncode == 0, again.stderr  # the worker is free again
    r = cli("study", RING_YAML, "--out", tmp_path / "x", "--scheduler", "tls://127.0.0.1:1")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "tls://" in r.stderr
    # a scheduler killed in the middle: one line per failure at most, no traceback flood
    p = subprocess.Popen(
        [
            *CLI,
            "study",
            str(RING_YAML),
            "--participants",
            "6",
            "--duration",
            "400",
            "--out",
            "kill",
            "--scheduler",
            address,
        ],
        cwd=here,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(6)
    sched.kill()
    _, err = p.communicate(timeout=180)
    assert "Traceback" not in err and "distributed" not in err, err[-2000:]


def test_the_file_is_valid_on_its_own_and_dotted_keys_keep_defaults(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_s: .inf\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: duration_s"):
        load_scenario(bad, parse_set("duration_s=5"))
    scn = load_scenario(RING_YAML, parse_set("population.reaction_time_s.center=1.3"))
    rt = scn.population.reaction_time_s
    assert (rt.center, rt.spread, rt.lo, rt.hi) == (1.3, 0.25, 0.5, 1.6)
    with pytest.raises(ScenarioError, match=r"^--set population\.reaction_time_s\.center"):
        load_scenario(RING_YAML, parse_set("population.reaction_time_s.center=9"))
    for text, needle in (
        ("vehicle.max_speed_mps=30", "does nothing on the ring"),
        ("traffic.length_m=6", "more than a car and traffic.min_gap_m apart"),
        ("traffic.min_gap_m=2.5", "(7.5 m)"),  # exactly 7.5 m: SUMO inserts none
        ("traffic.eidm_params={vehdynamics: 1}", "change nothing"),
    ):
        with pytest.raises(ScenarioError, match=re.escape(needle)):
            load_scenario(RING_YAML, parse_set("traffic.car_follow_model=EIDM"), parse_set(text))
    with pytest.raises(ScenarioError, match="do not fit"):
        load_scenario(
            ROOT / "scenarios" / "phantom_highway.yaml",
            parse_set("traffic.density_veh_per_km_lane=140"),
            parse_set("traffic.length_m=30"),
        )


def test_help_shows_defaults_only_where_there_are_some(capsys):
    from hsc_cosim.cli import parser as make_parser

    parser = make_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, command in sub.choices.items():
        text = command.format_help()
        assert "(default: None)" not in text and "(default: [])" not in text, name
        assert "(default: False)" not in text, name
    assert main(["pedal-emulator", "--rate", "1e-9"]) == 2  # sends nothing: refused
    assert "--rate" in capsys.readouterr().err


def test_a_users_analysis_module_never_shadows_the_package(tmp_path):
    (tmp_path / "analysis.py").write_text("MINE = True\n")
    (tmp_path / "sumo_net.py").write_text("MINE = True\n")
    code = (
        "import analysis, sumo_net; assert analysis.MINE and sumo_net.MINE; "
        "from hsc_cosim.analysis.report import analyze_ring as analyze; "
        "from hsc_cosim.sumo_net.ring import build_ring; print('ok')"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


@pytest.mark.sumo
def test_a_replay_puts_every_car_where_it_was(tmp_path, xvfb):
    run = tmp_path / "run"
    assert (
        main(
            ["run", str(RING_YAML), "--condition", "haptic", "--duration", "30", "--out", str(run)]
        )
        == 0
    )
    listing = sorted(p.relative_to(run) for p in run.rglob("*"))
    r = cli("replay", run)
    assert r.returncode == 0 and "replayed 300 steps" in r.stdout, r.stderr
    assert "within 0 m" in r.stdout  # headless: SUMO has every car where it was recorded
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == listing  # nothing written
    assert verify_run(run)[1] is None
    r = subprocess.run(
        [*CLI, "replay", str(run), "--gui", "--speed", "20"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "DISPLAY": xvfb},
    )
    assert r.returncode == 0 and "replayed 300 steps" in r.stdout, r.stderr
    (run / "run.json").unlink()
    r = cli("replay", run)
    assert r.returncode == 2 and "not a complete run" in r.stderr


@pytest.mark.sumo
def test_a_long_run_shows_its_progress(tmp_path):
    r = cli("run", RING_YAML, "--condition", "idm", "--duration", "900", "--out", tmp_path / "r")
    assert r.returncode == 0 and "sim s" in r.stderr, r.stderr


@pytest.mark.sumo
def test_the_highway_report_has_provenance_definitions_and_a_lane_figure(tmp_path):
    out = tmp_path / "hw"
    assert (
        main(
            [
                "study",
                str(HIGHWAY),
                "--penetrations",
                "0,0.1",
                "--duration",
                "200",
                "--set",
                "metrics.warmup_s=50",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = (out / "report.md").read_text()
    for needle in (
        "## Provenance",
        "- **Command**: `hsc-cosim study",
        "- **Rerun**",
        "--penetrations 0,0.1",
        "## Definitions",
        "`stop_and_go_share`",
        "## Appendix: the resolved scenario",
        "lane_time_space.png",
        "**Few sessions**",
    ):
        assert needle in report, needle
    assert (out / "figures" / "lane_time_space.png").stat().st_size > 10_000
    # only the 0 % session complete: the report says so
    for run in (out / "runs").glob("p0.1-*"):
        (run / "metrics.json").write_text("{}")
    assert main(["analyze", str(out)]) == 0
    assert "Only the 0 % sessions are complete" in (out / "report.md").read_text()


@pytest.mark.sumo
def test_an_interrupted_validation_says_how_to_resume(tmp_path):
    p = subprocess.Popen(
        [
            *CLI,
            "study",
            str(RING_YAML),
            "--population-seeds",
            "1-2",
            "--participants",
            "2",
            "--conditions",
            "manual",
            "--duration",
            "86400",
            *LONG,
            "--out",
            str(tmp_path / "v"),
        ],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(8)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "rerun with --resume" in err, err


def test_a_failed_pooling_leaves_no_old_report(tmp_path, capsys):
    from hsc_cosim.analysis.pooled import POOLED

    (tmp_path / "populations.json").write_text('{"seeds": [1, 2]}')
    for name in POOLED:
        (tmp_path / name).write_text("old")
    assert main(["analyze", str(tmp_path)]) == 2  # pop1/ and pop2/ are not there
    assert not any((tmp_path / name).exists() for name in POOLED)


def test_pooled_rates_without_sessions_and_paired_comparisons():
    from hsc_cosim.analysis.pooled import _pooled_markdown
    from hsc_cosim.analysis.report import same_people

    table = pd.DataFrame(
        [
            {
                "metric": "collision_after_failure",
                "condition": "haptic",
                "value": float("nan"),
                "ci_low": float("nan"),
                "ci_high": float("nan"),
                "count": "0/0",
                "paper": 0.0,
                "paper_ci_low": 0.0,
                "paper_ci_high": 0.14,
            }
        ]
    )
    text = _pooled_markdown(table)
    assert "nan" not in text and "- (no sessions)" in text

    def plan(drivers="synthetic", pop=1, seed=1, people=(1, 2)):
        return {
            "drivers": drivers,
            "scenario": {"population": {"seed": pop}, "seed": seed},
            "sessions": [{"participant": k, "condition": "manual"} for k in people],
        }

    assert same_people(plan(), plan(people=(2, 3)))
    assert not same_people(plan(), plan(pop=2)) and not same_people(plan(), plan(seed=2))
    assert not same_people(plan("live"), plan("live"))  # people: never paired by number


def test_penetration_figures_set_their_lines_apart(tmp_path, monkeypatch):
    """Two lines at the same rates: their points (and error bars) do not overlap."""
    import hsc_cosim.analysis.open_road_report as hr

    drawn = {}
    monkeypatch.setattr(hr, "save_figure", lambda fig, out: drawn.setdefault("fig", fig) and out)
    rows = [
        {
            "condition": c,
            "controller": "pi_saturation",
            "penetration": p,
            "metric": "speed_std_mps",
            "n": 3,
            "mean": 1.0,
            "ci_low": 0.5,
            "ci_high": 1.5,
            "change": 0.0,
            "change_ci_low": 0.0,
            "change_ci_high": 0.0,
        }
        for c in ("haptic", "automated")
        for p in (0.0, 0.05, 0.1)
    ]
    hr._figure(pd.DataFrame(rows), "speed_std_mps", "speed std", tmp_path / "f.png")
    lines = [ln for ln in drawn["fig"].axes[0].lines if len(ln.get_xdata()) == 3]
    xs = sorted({tuple(ln.get_xdata()) for ln in lines})  # a line, its caps: one x each
    assert len(xs) == 2 and xs[0] != xs[1]
    assert all(abs(a - b) < 1 for a, b in zip(*xs, strict=True))  # apart, not elsewhere
