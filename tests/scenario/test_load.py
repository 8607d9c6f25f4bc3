"""Strict scenario loading and the command line's handling of bad input."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from hsc_cosim.models.driver import participant
from hsc_cosim.scenario.load import Override, load_scenario, parse_set
from hsc_cosim.scenario.schema import ScenarioError
from tests.conftest import RING_YAML, ROOT


def test_default_scenario_is_the_paper_setup():
    scn = load_scenario(RING_YAML)
    assert scn.network.radius_m == 42.0
    assert scn.traffic.n_vehicles + 1 == 21
    assert scn.duration_s == 480.0
    assert scn.controller.dx0_m == (4.5, 5.25, 6.0)
    assert scn.controller.brake_pid.ki == -0.04
    assert scn.substeps == 5


DEEP = "a: " + "[" * 20000 + "]" * 20000 + "\n"
BAD = [
    ("durationn_s: 10\n", "durationn_s: not a key"),
    ("network:\n  radius_m: -3\n", "network.radius_m"),
    ("network:\n  radius_m: 2\n", "network.radius_m"),
    ("traffic:\n  n_vehicles: 60\n", "traffic.n_vehicles"),
    ("duration_s: 0\n", "duration_s"),
    ("duration_s: ten\n", "duration_s"),
    ("substep_s: 0.03\n", "substep_s"),
    ("traffic:\n  car_follow_model: Krauss\n", "traffic.car_follow_model"),
    ("controller:\n  dx0_m: [6, 5, 4]\n", "dx0_m"),
    ("- a\n- b\n", "mapping"),
    ("network: [1, 2\n", "YAML"),
    # strict: no duplicates, no coercion, no empty file, no aliases
    ("seed: 1\nseed: 2\n", "duplicate key 'seed'"),
    ("seed: true\n", "seed: Input should be a valid integer"),
    ('duration_s: "60"\n', "duration_s: Input should be a valid number"),
    ("", "empty scenario file"),
    ("seed: &s 1\nparticipant: *s\n", "aliases"),
    (DEEP, "nested too deeply"),
    ("kind: river\n", "kind"),
    # non-finite and huge numbers are never physics
    ("duration_s: .inf\n", "duration_s: Input should be a finite number"),
    ("duration_s: 1e15\n", "duration_s: Input should be less than or equal to 86400"),
    ("duration_s: 1.0e-9\n", "duration_s: shorter than one step"),
    ("substep_s: 1e-320\n", "substep_s: more than 1000 sub-steps"),
    ("failure:\n  max_after_s: 1e12\n", "failure.max_after_s"),
    (
        "controller:\n  accel_pid: {kp: .nan, ki: 0, kd: 0}\n",
        "accel_pid.kp: Input should be a finite number",
    ),
    ("vehicle:\n  mass_kg: .inf\n", "vehicle.mass_kg"),
    ("seed: 2147483648\n", "seed: Input should be less than or equal to 2147483647"),
    ("participant: 1000000000000\n", "participant"),
    ("network:\n  arc_points: 100000000\n", "network.arc_points"),
    (
        "population:\n  reaction_time_s: {center: 1, spread: .inf, lo: 0.5, hi: 1.5}\n",
        "population.reaction_time_s.spread",
    ),
    (
        "population:\n  reaction_time_s: {kind: normal, center: 1, spread: 5, lo: 0.999, hi: 1}\n",
        "holds 8.0e-05 of the distribution",
    ),
    (
        "population:\n  reaction_time_s: {center: 100, spread: 0.1, lo: 90, hi: 110}\n",
        "population.reaction_time_s: [lo, hi] must lie within",
    ),
    ('name: "../../escaped"\n', "name: String should match pattern"),
    ('traffic:\n  car_follow_model: EIDM\n  eidm_params: {"x\\" y": 1}\n', "SUMO's EIDM"),
    ("traffic:\n  car_follow_model: EIDM\n  eidm_params: {accel: -5}\n", "not one of SUMO's EIDM"),
    ("traffic:\n  eidm_params: {treaction: 0.5}\n", "eidm_params: needs car_follow_model EIDM"),
    ("kind: highway\nnetwork:\n  length_m: .inf\n", "network.length_m"),
    ("kind: highway\nmax_equipped: 1e12\n", "max_equipped"),
    ("kind: highway\nmax_equipped: 1000000000000\n", "max_equipped"),
]


@pytest.mark.parametrize("yaml_text, needle", BAD)
def test_bad_scenarios_are_refused_in_one_line(tmp_path, yaml_text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    t0 = time.process_time()
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert time.process_time() - t0 < 5.0  # refused, not a hang (CPU seconds)
    assert needle in str(err.value) and str(path) in str(err.value)
    assert "\n" not in str(err.value)


def test_fixed_and_defaulted_scenarios(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("{}\n")
    assert load_scenario(path) == load_scenario(tmp_path / "ok.yaml")
    path.write_text(
        "population:\n  reaction_time_s: {kind: normal, center: 1, spread: 0.3, "
        "lo: 1, hi: 1}\nduration_s: 2e2\n"
    )
    scn = load_scenario(path)
    assert scn.duration_s == 200.0  # YAML 1.2 float without a dot
    assert participant(scn.population, 7).reaction_time_s == 1.0  # lo == hi: fixed


def test_set_overrides_are_validated_and_name_the_flag(tmp_path):
    ov = parse_set("traffic.tau_s=1.2")
    assert (ov.key, ov.value, ov.source) == ("traffic.tau_s", 1.2, "--set traffic.tau_s")
    assert load_scenario(RING_YAML, ov).traffic.tau_s == 1.2
    assert load_scenario(RING_YAML, parse_set("failure.enabled=false")).failure.enabled is False
    for text, needle in (
        ("traffic.tau_s=20", "--set traffic.tau_s: Input should be less"),
        ("traffic.tau_ss=0.1", "--set traffic.tau_ss: not a key"),
        ("traffic.sigma=0.3", "--set traffic.sigma: not a key: SUMO's IDM and EIDM ignore sigma"),
        ("seed.x=1", "--set seed.x: seed is a value"),
        ("seed", "expected KEY=VALUE"),
        ("seed=", "no value"),
        ("../x=1", "expected KEY=VALUE"),
        ("duration_s=.nan", "--set duration_s: Input should be a finite"),
    ):
        with pytest.raises(ScenarioError, match=re.escape(needle)):
            load_scenario(RING_YAML, parse_set(text))
    bad = Override("participant", 0, "--participant")
    with pytest.raises(ScenarioError, match=r"^--participant: Input should be greater"):
        load_scenario(RING_YAML, bad)


@pytest.mark.parametrize("yaml_text, needle", BAD[:11])
def test_bad_scenarios_fail_in_one_line(tmp_path, yaml_text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert needle in str(err.value)
    assert "\n" not in str(err.value)
    proc = subprocess.run(
        [sys.executable, "-m", "hsc_cosim.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    )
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
        "import sys, hsc_cosim.metrics.ring, analysis.summary; "
        "assert 'libsumo' not in sys.modules and 'traci' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_an_open_roads_recording_is_one_key_away():
    """``output.recording``: the default records every car every second on any open road,
    ``all`` every step (the red-light counts are read every step either way); the ring
    has no such key."""
    highway = ROOT / "scenarios" / "highway.yaml"
    scn = load_scenario(highway)
    assert scn.output.recording == "default" and scn.recording_period_s == 1.0
    full = load_scenario(highway, parse_set("output.recording=all"))
    assert full.recording_period_s == full.step_length_s == 0.1
    odd = load_scenario(highway, parse_set("step_length_s=0.3"), parse_set("substep_s=0.1"))
    assert odd.recording_period_s == 0.9  # the whole number of steps nearest 1 s
    slow = load_scenario(highway, parse_set("step_length_s=1"), parse_set("substep_s=0.02"))
    assert slow.recording_period_s == 1.0
    with pytest.raises(ScenarioError, match=r"output\.recording"):
        load_scenario(highway, parse_set("output.recording=some"))
    with pytest.raises(ScenarioError, match=r"output\.recording"):
        load_scenario(RING_YAML, parse_set("output.recording=all"))
