"""The API examples in ``examples/`` run as a user runs them and print what they promise
(real SUMO)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.sumo


def example(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / name), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_the_ring_session_example_prints_its_metrics(tmp_path):
    p = example("ring_session.py", "--duration-s", "100", "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr
    assert "platoon_speed_std_mps: " in p.stdout and "platoon_speed_std_mps: None" not in p.stdout
    assert (tmp_path / "r" / "metrics.json").is_file()


def test_the_study_example_writes_a_report_and_its_table(tmp_path):
    out = tmp_path / "s"
    args = ("--participants", "2", "--conditions", "automated", "--duration-s", "100")
    p = example("condition_study.py", *args, "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert f"report: {out / 'report.md'}" in p.stdout and (out / "report.md").is_file()
    row = next(line.split() for line in p.stdout.splitlines() if line.startswith("automated"))
    assert math.isfinite(float(row[1]))  # the platoon's speed std over both sessions
