"""The Python API a notebook uses: settings as --set takes them, recorded as the command line
records them, and a study's sessions as one table (real SUMO)."""

from __future__ import annotations

import json

import pytest

from hsc_cosim import api
from hsc_cosim.scenario.schema import ScenarioError
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo
SHORT = {"duration_s": 100, "failure.enabled": False}


def test_a_session_records_the_settings_given_in_python(tmp_path):
    r = api.run(RING_YAML, "haptic", tmp_path / "r", {"traffic.tau_s": 1.2, **SHORT})
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["overrides"] == ["traffic.tau_s=1.2", "duration_s=100", "failure.enabled=false"]
    assert info["scenario"]["traffic"]["tau_s"] == 1.2 and r.run_info["steps"] == 1000


def test_a_setting_that_does_not_exist_is_one_line_naming_it(tmp_path):
    with pytest.raises(ScenarioError, match=r"settings\['traffic.tau'\]") as err:
        api.run(RING_YAML, "haptic", tmp_path / "r", {"traffic.tau": 1.2})
    assert "\n" not in str(err.value) and not (tmp_path / "r").exists()


def test_a_study_and_its_sessions_as_one_table(tmp_path):
    report = api.study(
        RING_YAML, tmp_path / "s", SHORT, participants=2, conditions=("automated",), workers=1
    )
    assert report == tmp_path / "s" / "report.md" and report.is_file()
    table = api.sessions(tmp_path / "s")
    assert list(table["session"]) == ["01-automated", "02-automated"]
    assert (table["status"] == "ok").all() and table["platoon_speed_std_mps"].notna().all()
    plan = json.loads((tmp_path / "s" / "study.json").read_text())
    assert plan["overrides"] == ["duration_s=100", "failure.enabled=false"]


def test_a_configuration_study_with_a_grid_from_python(tmp_path):
    from tests.sumo.test_staging import make_user_folder

    cfg = make_user_folder(tmp_path) / "my.sumocfg"
    r = api.run(cfg, "automated", tmp_path / "one", {"penetration": 0.2, "duration_s": 30.0})
    assert r.run_info["kind"] == "sumocfg" and r.run_info["overrides"] == [
        "penetration=0.2",
        "duration_s=30.0",
        'condition="automated"',
    ]
    again = api.run_metrics(tmp_path / "one")  # an open road's metrics, from its files
    assert again["speed_std_mps"] == r.metrics["speed_std_mps"] and again["vehicles"] > 0
    report = api.study(
        cfg,
        tmp_path / "s",
        {"duration_s": 30.0, "metrics.warmup_s": 5.0},
        conditions=["automated"],
        workers=1,
        penetrations=[0, 0.2],
        grid={"controller.kind": ["follower_stopper", "pi_saturation"]},
    )
    assert report.is_file()
    table = api.sessions(tmp_path / "s")  # 0 %: once, nobody is equipped
    assert len(table) == 3 and (table["status"] == "ok").all()
    assert set(table["controller.kind"].dropna()) == {"follower_stopper", "pi_saturation"}
    assert list(table["seed"]) == [1, 1, 1]
    with pytest.raises(ScenarioError, match=r"controller\.kind"):
        api.study(cfg, tmp_path / "t", grid={"controller.kind": ["nope"]})
    assert not (tmp_path / "t").exists()


@pytest.fixture(scope="module")
def user_cfg(tmp_path_factory):
    from tests.sumo.test_staging import make_user_folder

    return make_user_folder(tmp_path_factory.mktemp("cfg")) / "my.sumocfg"


@pytest.mark.parametrize(
    "call, needle",
    [
        (lambda c, o: api.study(RING_YAML, o, participants=0), "participants: an int"),
        (lambda c, o: api.study(RING_YAML, o, participants="4"), "participants: an int"),
        (lambda c, o: api.study(RING_YAML, o, conditions="haptic"), "conditions: a list"),
        (lambda c, o: api.study(RING_YAML, o, conditions=["haptic", "haptic"]), "without repeats"),
        (lambda c, o: api.study(RING_YAML, o, workers=1.5), "workers: an int"),
        (lambda c, o: api.study(RING_YAML, o, penetrations=[0.5]), "apply to open roads"),
        (lambda c, o: api.study(c, o, penetrations=[0, 0.0]), "penetrations: distinct"),
        (lambda c, o: api.study(c, o, penetrations=[float("nan")]), "penetrations: distinct"),
        (lambda c, o: api.study(c, o, penetrations=0.5), "penetrations: a list"),
        (lambda c, o: api.study(c, o, traffic_seeds=[1, 1]), "traffic_seeds: distinct"),
        (lambda c, o: api.study(c, o, grid={"controller.u_mps": [6.0, 6]}), "a value twice"),
        (lambda c, o: api.study(c, o, grid={"controller.u_mps": 6}), "grid['controller.u_mps']"),
        (lambda c, o: api.study(RING_YAML, o, settings=[("seed", 1)]), "settings: a mapping"),
        (lambda c, o: api.study(3, o), "path: a path"),
        (lambda c, o: api.run(RING_YAML, "bogus", o), "condition: one of"),
        (lambda c, o: api.run(RING_YAML, "haptic", o, force="yes"), "force: True or False"),
        (lambda c, o: api.run(RING_YAML, "haptic", 7), "out: a path"),
        (lambda c, o: api.run_metrics(o), "not a run directory"),
    ],
)
def test_a_bad_argument_is_one_line_and_nothing_is_written(user_cfg, tmp_path, call, needle):
    out = tmp_path / "out"
    with pytest.raises(ScenarioError) as err:
        call(user_cfg, out)
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert not out.exists()


def test_a_study_outside_the_main_guard_is_refused_naming_the_fix(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "mine.py"
    call = (
        f"api.study({str(RING_YAML)!r}, {str(tmp_path / 's')!r}, {{'duration_s': 20}}, "
        "participants=1, conditions=['automated'])"
    )
    script.write_text(f"from hsc_cosim import api\n\n{call}\n")
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "mine.py, line 3: api.study is called outside if __name__ ==" in last
    assert "put the call under that guard" in last
    assert proc.stderr.count("Traceback") == 1 and "worker process died" not in proc.stderr
    assert not (tmp_path / "s").exists()
