"""Strict scenario loading and the command line's handling of bad input."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hsc_cosim.config import ScenarioError, load_scenario

from .conftest import RING_YAML, ROOT


def test_default_scenario_is_the_paper_setup():
    scn = load_scenario(RING_YAML)
    assert scn.network.radius_m == 42.0
    assert scn.traffic.n_vehicles + 1 == 21
    assert scn.duration_s == 480.0
    assert scn.controller.dx0_m == (4.5, 5.25, 6.0)
    assert scn.controller.brake_pid.ki == -0.04
    assert scn.substeps == 5


@pytest.mark.parametrize(
    "yaml_text, needle",
    [
        ("durationn_s: 10\n", "durationn_s"),
        ("network:\n  radius_m: -3\n", "network.radius_m"),
        ("traffic:\n  n_vehicles: 60\n", "traffic.n_vehicles"),
        ("duration_s: 0\n", "duration_s"),
        ("duration_s: ten\n", "duration_s"),
        ("substep_s: 0.03\n", "substep_s"),
        ("traffic:\n  car_follow_model: Krauss\n", "traffic.car_follow_model"),
        ("controller:\n  dx0_m: [6, 5, 4]\n", "dx0_m"),
        ("- a\n- b\n", "mapping"),
        ("network: [1, 2\n", "YAML"),
    ],
)
def test_bad_scenarios_fail_in_one_line(tmp_path, yaml_text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert needle in str(err.value)
    assert "\n" not in str(err.value)
    proc = subprocess.run(
        [sys.executable, "-m", "hsc_cosim.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="duration_s"):
        load_scenario(RING_YAML, duration_s=-5.0)


def test_analysis_never_imports_libsumo():
    code = (
        "import sys, analysis.metrics, analysis.summary; "
        "assert 'libsumo' not in sys.modules and 'traci' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
