"""A study that states what must hold (``--expect``) fails a CI job when it does not, with a
JUnit XML report; a bad expectation is one line, exit 2, before anything runs (real SUMO)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest
from scipy import stats as sps

from hsc_cosim.cli import main
from tests.conftest import RING_YAML

STUDY = [
    "study",
    str(RING_YAML),
    "--participants",
    "2",
    "--conditions",
    "automated",
    "--workers",
    "1",
    "--set",
    "duration_s=100",
    "--set",
    "failure.enabled=false",
]


def study(tmp_path, *extra):
    return main([*STUDY, "--out", str(tmp_path / "s"), *extra])


@pytest.mark.sumo
def test_a_study_passes_and_fails_its_expectations_with_a_junit_report(tmp_path, capsys):
    junit = tmp_path / "junit.xml"
    code = study(
        tmp_path,
        "--expect",
        "automated:collisions<=0",
        "--expect",
        "automated:platoon_speed_std_mps<0.001",
        "--junit",
        str(junit),
    )
    out = capsys.readouterr().out
    assert code == 1, out
    assert "expect automated:collisions<=0: 0 over 2 sessions: ok" in out
    assert "expect automated:platoon_speed_std_mps<0.001:" in out and "FAILED" in out
    suite = ET.parse(junit).getroot()
    assert suite.get("tests") == "2" and suite.get("failures") == "1"
    failed = [c for c in suite if c.find("failure") is not None]
    assert [c.get("name") for c in failed] == ["automated:platoon_speed_std_mps<0.001"]


@pytest.mark.parametrize(
    "expect, needle",
    [
        ("automated:no_such_metric>=1", "'no_such_metric' is not a metric of this study"),
        ("haptic:collisions<=0", "'haptic' is not one of this study's conditions"),
        ("automated:collisions=>0", "GROUP:METRIC OP BOUND"),
        ("automated:collisions<=nan", "is not a finite number"),
        ("automated:collisions<=1e999", "is not a finite number"),
        ("automated:collisions<=haptic", "the baseline 'haptic' is not one of this study's"),
        ("automated:collisions<=automated:-10%", "is not another condition of the study"),
        ("automated:collisions<=idm:ten%", "the change 'ten%' is not a finite number"),
    ],
)
def test_a_bad_expectation_is_one_line_and_nothing_runs(tmp_path, capsys, expect, needle):
    assert study(tmp_path, "--expect", expect) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "s").exists()


def test_junit_needs_an_expectation_and_a_directory(tmp_path, capsys):
    assert study(tmp_path, "--junit", str(tmp_path / "j.xml")) == 2
    assert "--junit: needs at least one --expect" in capsys.readouterr().err
    assert (
        study(
            tmp_path,
            "--expect",
            "automated:collisions<=0",
            "--junit",
            str(tmp_path / "no" / "j.xml"),
        )
        == 2
    )
    assert "no directory" in capsys.readouterr().err and not (tmp_path / "s").exists()


def _junit_targets(tmp_path):
    """``--junit`` paths that must be refused before anything runs, with why."""
    scenario = tmp_path / "ring.yaml"
    scenario.write_text(RING_YAML.read_text())
    mine = tmp_path / "notes.txt"
    mine.write_text("my notes\n")
    (tmp_path / "s").mkdir()  # the study directory (new: empty)
    broken = tmp_path / "broken.xml"
    broken.symlink_to(tmp_path / "nowhere" / "x.xml")
    fifo = tmp_path / "pipe.xml"  # not /dev/null: a regression would replace it, as root
    os.mkfifo(fifo)
    return scenario, {
        "a directory": (tmp_path, "exists and is not a regular file"),
        "a named pipe": (fifo, "exists and is not a regular file"),  # a device alike
        "the scenario": (scenario, "is not a JUnit report of hsc-cosim study"),
        "someone's file": (mine, "is not a JUnit report of hsc-cosim study"),
        "a file of /proc": (Path("/proc/version"), "exists and is not a"),
        "the study's metrics.csv": (tmp_path / "s" / "metrics.csv", "inside the study"),
        "a broken link": (broken, "a broken symbolic link"),
    }


@pytest.mark.parametrize(
    "what",
    [
        "a directory",
        "a named pipe",
        "the scenario",
        "someone's file",
        "a file of /proc",
        "the study's metrics.csv",
        "a broken link",
    ],
)
def test_junit_is_refused_up_front_where_it_would_overwrite(tmp_path, capsys, what):
    scenario, targets = _junit_targets(tmp_path)
    path, needle = targets[what]
    before = path.read_bytes() if path.is_file() and not str(path).startswith("/proc") else None
    args = [
        "study",
        str(scenario),
        "--participants",
        "1",
        "--conditions",
        "automated",
        "--duration",
        "20",
        "--expect",
        "automated:collisions<=0",
        "--junit",
        str(path),
        "--out",
        str(tmp_path / "s"),
    ]
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and f"--junit {path}" in err[0] and needle in err[0], err
    assert not any((tmp_path / "s").iterdir())  # nothing ran
    if before is not None:
        assert path.read_bytes() == before


@pytest.mark.sumo
def test_an_expectation_against_idm_is_checked_on_the_paired_change(tmp_path, capsys):
    """``<= idm``: no worse than SUMO's own car; ``idm:-99%``: a reduction the automation
    does not reach. Each participant's session against idm's one; the JUnit report
    carries the estimate and its interval."""
    junit = tmp_path / "junit.xml"
    args = [*STUDY, "--out", str(tmp_path / "s"), "--participants", "3"]
    args[args.index("automated")] = "idm,automated"
    code = main(
        [
            *args,
            "--expect",
            "automated:platoon_speed_std_mps<=idm",
            "--expect",
            "automated:platoon_speed_std_mps<=idm:-99%",
            "--junit",
            str(junit),
        ]
    )
    out = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("expect ")]
    assert code == 1, out
    assert len(out) == 2 and out[0].endswith(": ok") and out[1].endswith(": FAILED"), out
    assert "over 3 pairs (each against idm's one session)" in out[0]
    table = pd.read_csv(tmp_path / "s" / "metrics.csv").set_index("condition")
    idm = table.loc["idm", "platoon_speed_std_mps"]
    d = table.loc["automated", "platoon_speed_std_mps"].to_numpy() - idm
    lo, hi = sps.t.interval(0.95, d.size - 1, loc=d.mean(), scale=sps.sem(d))
    assert hi <= 0  # the automation is no worse than SUMO's car: the whole interval
    cases = ET.parse(junit).getroot().findall("testcase")
    props = {p.get("name"): p.get("value") for p in cases[0].iter("property")}
    assert float(props["estimate"]) == pytest.approx(d.mean())
    assert float(props["ci_low"]) == pytest.approx(lo) and float(props["ci_high"]) == pytest.approx(
        hi
    )
    assert props["change"] == "difference" and props["baseline"] == "idm"
    assert cases[0].find("failure") is None
    failure = cases[1].find("failure").get("message")
    assert "expected <= -99 % against idm" in failure and " %, " in failure
