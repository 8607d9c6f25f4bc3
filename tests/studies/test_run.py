"""The study runner with real SUMO: parallel sessions, failures, resume, Dask, analysis,
and a study directory that never reports what it does not hold."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.studies.plan import (
    FIGURES,
    StudyError,
    check_session,
    complete_sessions,
    read_plan,
    ring_sessions,
)
from hsc_cosim.studies.run import run_study
from tests.conftest import RING_YAML, ROOT
from tests.studies.helpers import crash_participant_2

pytestmark = pytest.mark.sumo
CLI = [sys.executable, "-m", "hsc_cosim.cli"]


@pytest.fixture(scope="module")
def short(ring_scenario):
    return ring_scenario.model_copy(update={"duration_s": 20.0})


def complete(out: Path, name: str) -> bool:
    plan = read_plan(out)
    s = next(s for s in ring_sessions(100, ("manual", "haptic", "automated")) if s.name == name)
    return check_session(out, plan, s)[1] is None


def study_cli(out: Path, *extra: str, participants: int = 2, duration: float = 20.0) -> list:
    return [
        "study",
        str(RING_YAML),
        "--participants",
        str(participants),
        "--duration",
        str(duration),
        "--conditions",
        "manual,haptic",
        "--out",
        str(out),
        *extra,
    ]


@pytest.fixture(scope="session")
def finished_study(tmp_path_factory) -> Path:
    """The study of ``study_cli(out)`` (four short sessions), run once per test process;
    the tests that only read or damage it take a copy (:func:`copy_of`)."""
    out = tmp_path_factory.mktemp("shared") / "study"
    assert main(study_cli(out)) == 0
    return out


def copy_of(study: Path, out: Path) -> Path:
    """A copy of a finished study at ``out``, its files with their times."""
    shutil.copytree(study, out, symlinks=True)
    return out


def test_failing_session_does_not_stop_the_study(short, tmp_path):
    (tmp_path / "runs").mkdir(parents=True)
    (tmp_path / "study.json").write_text("{}")  # not a study: refused without --force
    with pytest.raises(OSError, match="already holds a study"):
        run_study(short, tmp_path, participants=3, conditions=("manual",), workers=2)
    (tmp_path / "study.json").unlink()
    (tmp_path / "runs" / "02-manual").write_text("not a run")  # not a study's: never replaced
    for force in (False, True):
        with pytest.raises(OSError, match="holds 'runs/02-manual', which is not part of a study"):
            run_study(
                short, tmp_path, participants=3, conditions=("manual",), workers=2, force=force
            )
    assert (tmp_path / "runs" / "02-manual").read_text() == "not a run"
    (tmp_path / "runs" / "02-manual").unlink()
    table = run_study(
        short, tmp_path, participants=3, conditions=("manual",), workers=2, force=True
    )
    assert (table["status"] == "ok").all()
    (tmp_path / "runs" / "02-manual.txt").mkdir()
    (tmp_path / "runs" / "02-manual.txt" / "x").write_text("")
    table = run_study(
        short, tmp_path, participants=3, conditions=("manual",), workers=2, resume=True
    )
    assert list(table["status"]) == ["skipped"] * 3


def test_a_session_that_cannot_run_is_recorded(short, tmp_path):
    run_study(short, tmp_path, participants=3, conditions=("manual",), workers=2)
    (tmp_path / "runs" / "02-manual" / "notes.txt").write_text("mine")  # not a run's file
    (tmp_path / "runs" / "02-manual" / "run.json").unlink()
    table = run_study(
        short, tmp_path, participants=3, conditions=("manual",), workers=2, resume=True
    )
    status = dict(zip(table["session"], table["status"], strict=True))
    assert status == {"01-manual": "skipped", "02-manual": "failed", "03-manual": "skipped"}
    assert "notes.txt" in table.set_index("session").loc["02-manual", "reason"]
    assert (tmp_path / "runs" / "02-manual" / "notes.txt").read_text() == "mine"  # not lost


def test_a_dying_worker_fails_only_its_session(short, tmp_path):
    table = run_study(
        short, tmp_path, participants=3, conditions=("manual",), workers=2, job=crash_participant_2
    )
    status = dict(zip(table["participant"], table["status"], strict=True))
    assert status == {1: "ok", 2: "failed", 3: "ok"}
    assert "died" in table.set_index("participant").loc[2, "reason"]
    assert complete(tmp_path, "01-manual") and complete(tmp_path, "03-manual")
    assert not complete(tmp_path, "02-manual")


def test_resume_after_an_interrupted_study(short, tmp_path):
    first = run_study(short, tmp_path, participants=2, conditions=("manual", "haptic"), workers=2)
    assert (first["status"] == "ok").all()
    # interrupt a session: a run directory without run.json is incomplete
    broken = tmp_path / "runs" / "02-haptic"
    mtimes = {p.name: (p / "run.json").stat().st_mtime_ns for p in (tmp_path / "runs").iterdir()}
    (broken / "run.json").unlink()
    assert not complete(tmp_path, "02-haptic")
    again = run_study(
        short, tmp_path, participants=2, conditions=("manual", "haptic"), workers=2, resume=True
    )
    status = dict(zip(again["session"], again["status"], strict=True))
    assert status == {
        "01-manual": "skipped",
        "01-haptic": "skipped",
        "02-manual": "skipped",
        "02-haptic": "ok",
    }
    assert complete(tmp_path, "02-haptic")
    for name in ("01-manual", "01-haptic", "02-manual"):
        assert (tmp_path / "runs" / name / "run.json").stat().st_mtime_ns == mtimes[name]


def test_corrupt_runs_are_failed_in_the_analysis_and_rerun_on_resume(
    finished_study, tmp_path, capsys
):
    out = copy_of(finished_study, tmp_path / "study")
    runs = out / "runs"
    text = (runs / "01-haptic" / "run.json").read_text()
    (runs / "01-haptic" / "run.json").write_text(text[: len(text) // 2])  # truncated JSON
    traj = runs / "02-manual" / "trajectories.parquet"
    traj.write_bytes(traj.read_bytes()[:1000])  # truncated Parquet
    assert main(["analyze", str(out)]) == 0  # the analysis survives both
    metrics = pd.read_csv(out / "metrics.csv").set_index("session")
    assert metrics.loc["01-haptic", "status"] == "failed"
    assert "01-haptic/run.json" in metrics.loc["01-haptic", "reason"]
    assert metrics.loc["02-manual", "status"] == "failed"
    assert "trajectories.parquet" in metrics.loc["02-manual", "reason"]
    report = (out / "report.md").read_text()
    assert "2 sessions complete, 2 failed" in report and "02-manual" in report
    capsys.readouterr()
    assert main([*study_cli(out), "--resume"]) == 0
    assert "4/4 sessions complete" in capsys.readouterr().out
    table = pd.read_csv(out / "sessions.csv").set_index("session")
    assert table.loc["01-haptic", "status"] == "ok" and table.loc["02-manual", "status"] == "ok"
    assert table.loc["01-manual", "status"] == "skipped"


def test_stale_sessions_csv_never_marks_missing_runs_ok(finished_study, tmp_path, capsys):
    out = copy_of(finished_study, tmp_path / "study")
    capsys.readouterr()
    assert main(study_cli(out)) == 2  # a new study into a finished one: refused
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0] and "--force" in err[0]
    # an interrupted rerun: two sessions lost their run.json, the old listing says ok
    for name in ("01-manual", "02-haptic"):
        (out / "runs" / name / "run.json").unlink()
    assert main(["analyze", str(out)]) == 0
    metrics = pd.read_csv(out / "metrics.csv").set_index("session")
    assert list(metrics["status"]) == ["failed", "ok", "ok", "failed"]
    assert "2 sessions complete, 2 failed" in (out / "report.md").read_text()
    assert complete_sessions(out) == (2, 4)


def test_a_study_directory_refuses_other_settings(finished_study, tmp_path, capsys):
    out = copy_of(finished_study, tmp_path / "study")
    capsys.readouterr()
    for extra, needle in (
        (["--seed", "9"], "seed 9"),
        (["--duration", "30"], "duration_s 30"),
        (["--set", "traffic.tau_s=1.1"], "traffic.tau_s"),
        (["--population-seed", "3"], "population.seed 3"),
    ):
        args = study_cli(out, "--resume", *extra)
        if extra[0] == "--duration":
            args = study_cli(out, "--resume", duration=30.0)
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "another study" in err[0] and needle in err[0], err
    assert main(study_cli(out, "--resume", participants=3)) == 2  # other sessions
    assert "sessions" in capsys.readouterr().err
    plan = json.loads((out / "study.json").read_text())
    assert plan["scenario"]["duration_s"] == 20.0 and len(plan["sessions"]) == 4
    # a run made with other settings in the study's place is not the study's data
    foreign = tmp_path / "foreign"
    assert main(study_cli(foreign, "--seed", "9")) == 0
    (out / "runs" / "02-manual").rename(tmp_path / "old")
    (foreign / "runs" / "02-manual").rename(out / "runs" / "02-manual")
    assert main(["analyze", str(out)]) == 0
    metrics = pd.read_csv(out / "metrics.csv").set_index("session")
    assert metrics.loc["02-manual", "status"] == "failed"
    assert "other settings (seed 9" in metrics.loc["02-manual", "reason"]


def test_two_writers_one_study_directory(tmp_path):
    out = tmp_path / "study"
    cmd = [*CLI, *study_cli(out, participants=4, duration=480.0)]
    first = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 60
    while not (out / "study.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    second = subprocess.run(
        [*cmd[:-2], "--out", str(out), "--resume"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert second.returncode == 2, second.stderr
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "another process is writing this study" in lines[0]
    analyze = subprocess.run(
        [*CLI, "analyze", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert analyze.returncode == 2 and "another process" in analyze.stderr
    stdout, _ = first.communicate(timeout=300)
    assert first.returncode == 0 and "8/8 sessions complete, 0 failed" in stdout
    assert complete_sessions(out) == (8, 8)
    assert not list(out.rglob("*.tmp"))


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def test_workers_end_with_a_killed_study(tmp_path):
    out = tmp_path / "study"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "2",
        "--conditions",
        "automated",
        "--duration",
        "6000",
        "--set",
        "failure.enabled=false",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        [*CLI, *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 90
        started = [out / "runs" / f"0{k}-automated" / "sumo" / "ring.rou.xml" for k in (1, 2)]
        while not all(p.exists() for p in started) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(p.exists() for p in started), "the sessions did not start"
        workers = [
            p
            for p in _children(proc.pid)
            if "spawn" in Path(f"/proc/{p}/cmdline").read_text().replace("\0", " ")
        ]
        assert len(workers) >= 2
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed = time.monotonic()
    while any(Path(f"/proc/{w}").exists() for w in workers) and time.monotonic() < killed + 30:
        time.sleep(0.05)
        for w in workers:  # reap them if they were re-parented to us
            try:
                os.waitpid(w, os.WNOHANG)
            except ChildProcessError:
                pass
    alive = [
        w
        for w in workers
        if Path(f"/proc/{w}").exists()
        and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0]
    ]
    assert not alive, f"workers {alive} outlived their study"
    # the sessions were 6000 s of simulation (several seconds each): the workers died with
    # the study, not after finishing them
    assert time.monotonic() - killed < 5.0
    assert complete_sessions(out) == (0, 2)


def test_ctrl_c_reports_the_sessions_complete_on_disk(tmp_path):
    out = tmp_path / "study"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "6",
        "--conditions",
        "manual",
        "--duration",
        "200",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        [*CLI, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while len(list(out.glob("runs/*/run.json"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    done, total = complete_sessions(out)
    assert done >= 3 and total == 6
    assert f"interrupted; {done} of 6 sessions complete" in err
    table = pd.read_csv(out / "sessions.csv")
    assert len(table) == 6 and (table["status"] == "ok").sum() == done


def test_unreachable_scheduler_is_one_line_and_writes_nothing(short, tmp_path, capsys, monkeypatch):
    out = tmp_path / "study"
    monkeypatch.setattr("hsc_cosim.studies.workers.SCHEDULER_TIMEOUT_S", 1.0)
    with pytest.raises(StudyError, match="cannot reach the scheduler"):
        run_study(short, out, participants=2, conditions=("manual",), scheduler="tcp://127.0.0.1:9")
    assert not out.exists()  # refused before the directory is touched: a rerun is not refused
    assert main(study_cli(out, "--scheduler", "127.0.0.1:9")) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err


def test_dask_local_cluster(short, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        table = run_study(
            short,
            tmp_path,
            participants=2,
            conditions=("manual",),
            scheduler=cluster.scheduler_address,
        )
    assert (table["status"] == "ok").all() and len(table) == 2
    assert complete(tmp_path, "02-manual")


def test_study_cli_writes_the_report(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["study", str(RING_YAML), "--participants", "2", "--duration", "90", "--out", str(out)]
    assert main(args) == 0
    assert "report:" in capsys.readouterr().out
    for name in ("study.json", "sessions.csv", "metrics.csv", "stats.csv", "report.md"):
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


def test_a_study_shorter_than_the_transient_is_analysed_with_warnings(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(study_cli(out, duration=30.0)) == 0
    metrics = pd.read_csv(out / "metrics.csv")
    assert (metrics["status"] == "ok").all()
    assert metrics["jam_lifetime_s"].isna().all() and metrics["throughput_veh_per_min"].isna().all()
    assert metrics["warnings"].str.contains("no analysis window").all()
    report = (out / "report.md").read_text()
    assert "Warnings" in report and "no analysis window" in report
    assert len(list((out / "figures").glob("*.png"))) >= 4


def test_study_cli_bad_input(tmp_path, capsys):
    assert main(["study", str(RING_YAML), "--conditions", "manual,bogus"]) == 2
    assert main(["study", str(RING_YAML), "--participants", "0"]) == 2
    assert main(["study", str(RING_YAML), "--participants", "1000000000"]) == 2
    assert main(["study", str(RING_YAML), "--conditions", "idm,idm"]) == 2  # idm: a condition
    assert main(["analyze", str(tmp_path)]) == 2
    assert main(["analyze", str(tmp_path / "nowhere")]) == 2
    assert not list(tmp_path.iterdir())  # no lock, no directory left behind
    (tmp_path / "study.json").write_text('{"truncated": ')
    assert main(["analyze", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 7 and all(e.startswith("hsc-cosim: error:") for e in err)
    assert "study.json" in err[-1]


def test_sumo_warnings_go_to_the_session_log_not_the_console(tmp_path):
    out = tmp_path / "study"
    late = "population.takeover_time_s={kind: lognormal, center: 5, spread: 0, lo: 5, hi: 5}"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "1",
        "--conditions",
        "automated",
        "--duration",
        "150",
        "--set",
        "failure.time_s=150",
        "--set",
        late,
        "--out",
        str(out),
    ]
    proc = subprocess.run([*CLI, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    metrics = pd.read_csv(out / "metrics.csv")
    assert bool(metrics.loc[0, "collision_after_failure"])  # the late takeover crashed
    log = (out / "runs" / "01-automated" / "sumo" / "sumo.log").read_text()
    assert "collision with vehicle" in log
    assert "Warning" not in proc.stderr and "Warning" not in proc.stdout


def test_force_never_deletes_what_is_not_the_studys(finished_study, tmp_path, capsys):
    out = copy_of(finished_study, tmp_path / "study")
    assert {p.name for p in (out / "figures").iterdir()} <= set(FIGURES)
    for extra in ("figures/my_annotated.png", "runs/01-manual/notes.txt", "runs/extra/keep.csv"):
        path = out / extra
        path.parent.mkdir(exist_ok=True)
        path.write_text("mine")
        capsys.readouterr()
        assert main([*study_cli(out), "--force"]) == 2
        one = capsys.readouterr().err.strip().splitlines()
        assert len(one) == 1 and extra in one[0], one
        assert path.read_text() == "mine"
        path.unlink()
    assert main([*study_cli(out), "--force"]) == 0


def test_a_study_with_no_usable_session_is_reported_not_crashed(finished_study, tmp_path, capsys):
    out = copy_of(finished_study, tmp_path / "study")
    shutil.rmtree(out / "runs")
    assert main(["analyze", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "0 sessions complete, 4 failed" in report
    metrics = pd.read_csv(out / "metrics.csv")
    assert (metrics["status"] == "failed").all()
    assert metrics["reason"].str.contains("run.json: missing").all()


def test_an_incomplete_manifest_is_not_a_complete_run(finished_study, tmp_path):
    out = copy_of(finished_study, tmp_path / "study")
    run = out / "runs" / "01-manual"
    info = json.loads((run / "run.json").read_text())
    del info["files"]["ego.parquet"]
    (run / "run.json").write_text(json.dumps(info))
    assert not complete(out, "01-manual")
    assert (
        "lists no ego file"
        in check_session(out, read_plan(out), ring_sessions(1, ("manual",))[0])[1]
    )


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda p: p.update(sessions=[]), "no sessions"),
        (lambda p: p.update(kind="highway"), "kind or build"),
        (lambda p: p["sessions"].append(p["sessions"][0]), "a session twice"),
        (lambda p: p["sessions"][0].update(condition="../../etc"), "not one of this study's"),
        (lambda p: p["scenario"].update(seed=-1), "seed"),
    ],
)
def test_a_hand_edited_manifest_is_one_line(finished_study, tmp_path, capsys, edit, needle):
    out = copy_of(finished_study, tmp_path / "study")
    plan = json.loads((out / "study.json").read_text())
    edit(plan)
    (out / "study.json").write_text(json.dumps(plan))
    capsys.readouterr()
    assert main(["analyze", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "study.json" in err[0] and needle in err[0], err


def test_resume_names_the_first_differing_session(finished_study, tmp_path, capsys):
    out = copy_of(finished_study, tmp_path / "study")
    capsys.readouterr()
    swapped = [a if a != "manual,haptic" else "haptic,manual" for a in study_cli(out, "--resume")]
    assert main(swapped) == 2
    err = capsys.readouterr().err
    assert "sessions[0].condition haptic (the study's: manual)" in err


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_an_interrupted_study_writes_its_log_without_tracebacks(tmp_path, how):
    out = tmp_path / "study"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "6",
        "--conditions",
        "manual",
        "--duration",
        "300",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        [*CLI, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while len(list(out.glob("runs/*/run.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    if how == "ctrl-c":  # the terminal signals the whole process group
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "sessions complete" in err
    table = pd.read_csv(out / "sessions.csv")
    done, _ = complete_sessions(out)
    assert len(table) == 6 and (table["status"] == "ok").sum() == done >= 2


def test_several_populations_are_pooled_with_intervals(tmp_path, capsys):
    out = tmp_path / "validation"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "3",
        "--duration",
        "120",
        "--population-seeds",
        "1-2",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert "18/18 sessions complete, 0 failed, 2 populations" in capsys.readouterr().out
    for seed in (1, 2):
        plan = json.loads((out / f"pop{seed}" / "study.json").read_text())
        assert plan["scenario"]["population"]["seed"] == seed
    per = pd.read_csv(out / "populations.csv")
    assert list(per["population_seed"]) == [1, 2] and (per["sessions"] == 9).all()
    pooled = pd.read_csv(out / "pooled.csv").set_index(["metric", "condition"])
    manual = pooled.loc[("jam_not_dissipated", "manual")]
    assert manual["count"].endswith("/6") and 0 <= manual["ci_low"] <= manual["ci_high"] <= 1
    assert pooled.loc[("jam_not_dissipated", "automated"), "paper"] == 0.0
    std = pooled.loc[("ego_speed_std_mps", "manual")]
    assert std["ci_low"] <= std["value"] <= std["ci_high"]
    report = (out / "report.md").read_text()
    assert "Per population" in report and "19-59 %" in report  # the paper's 9/24 interval
    check = pd.read_csv(out / "predictive.csv", keep_default_na=False)
    rates = check[check["kind"] == "rate"]
    assert set(rates["metric"]) == {"jam_not_dissipated"}  # 120 s: no failure, no collision
    assert len(rates) == 3 and (rates["studies"] == 2).all()
    assert (check["p5"].astype(float) <= check["p95"].astype(float)).all()
    assert "Predictive check" in report and (out / "predictive_check.png").is_file()
    assert "2 studies of 3 participants" in report and "24 participants" not in report
    assert "Incomplete populations" not in report and list(per["failed"]) == [0, 0]
    assert main(["analyze", str(out)]) == 0  # rebuilt from the runs
    for script, extra, needle in (
        ("predictive_bootstrap.py", ["--studies", "20"], "of 3 inside"),
        ("pedal_activity.py", [], "| manual | "),
    ):
        proc = subprocess.run(
            [sys.executable, str(ROOT / "experiments" / script), str(out), *extra],
            capture_output=True,
            text=True,
            check=False,
        )
        assert proc.returncode == 0 and needle in proc.stdout, proc.stdout + proc.stderr
    assert main([*args, "--resume"]) == 0  # same seeds: every session skipped
    capsys.readouterr()
    (out / "pop2" / "runs" / "03-haptic" / "run.json").unlink()  # one session lost
    assert main(["analyze", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "**Incomplete populations**: pop2 (1 of 9 failed)" in report
    assert list(pd.read_csv(out / "populations.csv")["failed"]) == [0, 1]
    assert main([*args[:-4], "--population-seeds", "1-3", "--out", str(out), "--resume"]) == 2
    assert "population seeds [1, 2]" in capsys.readouterr().err


def test_binomial_and_t_intervals():
    from hsc_cosim.analysis.stats import binomial_ci, mean_ci, poisson_ci

    lo, hi = binomial_ci(9, 24)  # the paper's manual count: 19-59 % (SPEC-NOTES)
    assert (round(100 * lo), round(100 * hi)) == (19, 59)
    assert binomial_ci(0, 24)[0] == 0.0 and round(100 * binomial_ci(0, 24)[1]) == 14
    lo, hi = mean_ci(np.array([1.0, 2.0, 3.0, 4.0]))
    assert lo == pytest.approx(2.5 - 3.182446 * np.std([1, 2, 3, 4], ddof=1) / 2)
    assert poisson_ci(0) == (0.0, pytest.approx(3.689, abs=1e-3))  # the "rule of 3.7"
    lo, hi = poisson_ci(10)  # Garwood's table: 4.795-18.39
    assert lo == pytest.approx(4.795, abs=1e-3) and hi == pytest.approx(18.39, abs=1e-2)


def test_the_predictive_check_places_the_paper_among_our_studies():
    """Synthetic tables: the statistics and rates of each study, their percentiles, and the
    paper's place among them (its percentile a mid-rank, inside the central 90 % or not)."""
    from hsc_cosim.analysis.pooled import percentile_of, predictive_check

    assert percentile_of(2.0, np.array([1.0, 2.0, 3.0, 4.0])) == 37.5
    assert percentile_of(9.0, np.array([1.0, 2.0])) == 100.0
    rng = np.random.default_rng(0)
    studies = []
    for k in range(10):
        rows = []
        for p in range(1, 25):
            for c, shift in (("manual", 1.0), ("haptic", 0.5), ("automated", 0.0)):
                rows.append(
                    {
                        "participant": p,
                        "condition": c,
                        "ego_speed_std_mps": shift + rng.normal(0, 0.5),
                        "jam_dissipated": bool(rng.random() > 0.4 * shift),
                        "collision_after_failure": c == "automated" and p <= k,
                    }
                )
        studies.append(pd.DataFrame(rows))
    check = predictive_check(studies).set_index(["kind", "metric", "a", "b"])
    t = check.loc[("statistic", "ego_speed_std_mps", "manual", "automated")]
    assert t["studies"] == 10 and t["p5"] <= t["p50"] <= t["p95"]
    assert t["paper"] == 4.8916 and t["inside"] == (t["p5"] <= 4.8916 <= t["p95"])
    crash = check.loc[("rate", "collision_after_failure", "automated", "")]
    assert crash["paper"] == 5 / 24 and crash["p50"] == pytest.approx(4.5 / 24)
    assert crash["inside"] and 40 < crash["paper_percentile"] < 70


def test_sumo_warnings_print_above_a_sessions_progress_bar(tmp_path):
    """A session of 600 s or more shows a progress bar; SUMO's warnings (here a collision)
    print on lines of their own above it, never in the middle of the bar."""
    late = "population.takeover_time_s={kind: lognormal, center: 5, spread: 0, lo: 5, hi: 5}"
    args = [
        "run",
        str(RING_YAML),
        "--condition",
        "automated",
        "--duration",
        "600",
        "--set",
        "failure.time_s=150",
        "--set",
        late,
        "--out",
        str(tmp_path / "run"),
    ]
    proc = subprocess.run([*CLI, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "session:" in proc.stderr  # the bar was drawn
    pieces = [p for line in proc.stderr.split("\n") for p in line.split("\r")]
    warned = [p for p in pieces if "Warning" in p]
    assert warned and all(p.startswith("Warning: Vehicle 'ego'; collision") for p in warned)


def _spawned(pid: int, fork: bool = False) -> list[int]:
    """Children of ``pid`` that are worker processes: spawned (``spawn_main``), or forked
    (the parent's own command line)."""
    mine = Path(f"/proc/{pid}/cmdline").read_bytes()
    out = []
    for kid in _children(pid):
        try:
            line = Path(f"/proc/{kid}/cmdline").read_bytes()
        except OSError:
            continue
        if (line == mine) if fork else (b"spawn_main" in line):
            out.append(kid)
    return out


def _interrupt_when(proc: subprocess.Popen, ready, limit_s: float = 120.0) -> None:
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) as soon as
    ``ready()``: polled every 5 ms."""
    deadline = time.monotonic() + limit_s
    while not ready() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, "the command ended before the moment came"
    os.killpg(proc.pid, signal.SIGINT)


SLOW_SITE = """import os, sys, time
if "--multiprocessing-fork" in sys.orig_argv:  # a spawned worker, while Python imports site
    open(os.path.join({folder!r}, "starting-%d" % os.getpid()), "w").close()
    end = time.monotonic() + 60
    while not os.path.exists(os.path.join({folder!r}, "go")) and time.monotonic() < end:
        time.sleep(0.01)
"""


def test_ctrl_c_while_the_workers_start_is_a_clean_interrupt(tmp_path):
    """Ctrl-C while a worker's interpreter is still starting (inside its import of site,
    held there by a sitecustomize until the interrupt was sent): Python's "Fatal Python
    error: init_import_site" before; now the worker starts with the interrupt held."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SLOW_SITE.format(folder=str(site)))
    out = tmp_path / "study"
    args = [
        "study",
        str(RING_YAML),
        "--participants",
        "2",
        "--conditions",
        "automated",
        "--duration",
        "20",
        "--out",
        str(out),
    ]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])]),
    }
    proc = subprocess.Popen(
        [*CLI, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        _interrupt_when(proc, lambda: bool(list(site.glob("starting-*"))))
    finally:
        (site / "go").touch()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Fatal Python error" not in err and "Traceback" not in err, err
    assert "interrupted; 0 of 2 sessions complete" in err  # none started after the Ctrl-C
    assert set(pd.read_csv(out / "sessions.csv")["status"]) == {"interrupted"}


def test_ctrl_c_during_the_analysis_is_a_clean_interrupt(tmp_path):
    out = tmp_path / "study"
    assert main(study_cli(out, participants=1)) == 0
    proc = subprocess.Popen(
        [*CLI, "analyze", str(out), "--force"],  # unchanged: without it, nothing to do
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    _interrupt_when(proc, lambda: _spawned(proc.pid, fork=True))  # the figures' pool forks
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "cannot join" not in err, err
