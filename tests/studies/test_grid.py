"""`study --grid`: a parameter grid as a study axis (the cross product with conditions and
participants, its values in metrics.csv and the session names, the report's tables and
figures, resume and fingerprint), and idm as a study condition; with the real SUMO."""

from __future__ import annotations

import csv

import pytest

from hsc_cosim.cli import main
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo
STUDY = [
    "study",
    str(RING_YAML),
    "--participants",
    "2",
    "--conditions",
    "idm,automated",
    "--duration",
    "100",
    "--grid",
    "controller.u_mps=6,7.5",
]


@pytest.fixture(scope="module")
def grid_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "study"
    assert main([*STUDY, "--out", str(out)]) == 0
    return out


def test_every_session_once_per_grid_value_and_idm_once(grid_study):
    names = sorted(p.name for p in (grid_study / "runs").iterdir())
    assert names == sorted(
        f"{p}-controller.u_mps={u}"
        for u in ("6", "7.5")
        for p in ("01-idm", "01-automated", "02-automated")
    )
    with (grid_study / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {float(r["controller.u_mps"]) for r in rows} == {6.0, 7.5}
    assert all(r["status"] == "ok" for r in rows)
    # the grid value is the session's: automated sessions differ, idm (SUMO drives) does not
    by = {(r["condition"], r["participant"], float(r["controller.u_mps"])): r for r in rows}
    assert (
        by["automated", "1", 6.0]["ego_speed_std_mps"]
        != by["automated", "1", 7.5]["ego_speed_std_mps"]
    )
    assert by["idm", "1", 6.0]["ego_speed_std_mps"] == by["idm", "1", 7.5]["ego_speed_std_mps"]


def test_the_report_has_a_table_and_a_figure_per_metric_against_the_key(grid_study):
    report = (grid_study / "report.md").read_text()
    assert "## Against `controller.u_mps`" in report and "| idm |" in report
    assert "--grid controller.u_mps=6,7.5" in report  # the rerun command carries the grid
    assert (grid_study / "figures" / "grid-controller.u_mps-platoon_speed_std_mps.png").is_file()
    # idm is no paired condition: the report says why there is no comparison
    assert "fewer than two conditions" not in report
    why = (
        "No comparison: the paper's tests pair each participant's drives in two of manual, "
        "haptic and automated, and this study has only automated; idm"
    )
    assert why in report


def test_resume_covers_the_grid(grid_study, capsys):
    assert main([*STUDY, "--out", str(grid_study), "--resume"]) == 0
    capsys.readouterr()
    other = [*STUDY[:-1], "controller.u_mps=6,8", "--out", str(grid_study), "--resume"]
    assert main(other) == 2
    assert "another study: grid" in capsys.readouterr().err


@pytest.mark.parametrize(
    "grid, needle",
    [
        ("nokey=1,2", "not a key of this scenario"),
        ("controller.u_mps=", "expected KEY=V1,V2"),
        ("controller.u_mps=6,,7", "expected KEY=V1,V2"),
        ("controller.u_mps=-1", "--grid controller.u_mps:"),
        ("controller.u_mps=6,6", "a value twice"),
        ("controller.u_mps=6.0,6", "a value twice"),  # one directory name: one value
        ("controller.u_mps=1e1,10", "a value twice"),
        ("failure.enabled=true,True", "a value twice"),
        ("condition=manual", "the study varies it itself (--conditions)"),
        ("name=a/b", "cannot name a directory"),
    ],
)
def test_a_bad_grid_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, grid, needle):
    out = tmp_path / "study"
    assert main(["study", str(RING_YAML), "--grid", grid, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


def test_the_reports_seeds_line_says_a_grid_over_the_traffic_seed(grid_study):
    import json

    from hsc_cosim.analysis.provenance import _seeds_line

    plan = json.loads((grid_study / "study.json").read_text())
    assert "traffic seed 1 (" in _seeds_line(plan, None, [1, 2])
    plan["grid"] = {"seed": [1001, 1002]}
    assert "traffic seeds 1001, 1002 (--grid)" in _seeds_line(plan, None, [1, 2])
