"""The Python API a notebook uses: settings as --set takes them, recorded as the command line
records them, and a study's sessions as one table (real SUMO)."""

from __future__ import annotations

import json

import pytest

from hsc_cosim import api
from hsc_cosim.config import ScenarioError

from .conftest import RING_YAML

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
    report = api.study(RING_YAML, tmp_path / "s", SHORT, participants=2,
                       conditions=("automated",), workers=1)  # fmt: skip
    assert report == tmp_path / "s" / "report.md" and report.is_file()
    table = api.sessions(tmp_path / "s")
    assert list(table["session"]) == ["01-automated", "02-automated"]
    assert (table["status"] == "ok").all() and table["platoon_speed_std_mps"].notna().all()
    plan = json.loads((tmp_path / "s" / "study.json").read_text())
    assert plan["overrides"] == ["duration_s=100", "failure.enabled=false"]


def test_a_configuration_study_with_a_grid_from_python(tmp_path):
    from .test_sumocfg import make_user_folder

    cfg = make_user_folder(tmp_path) / "my.sumocfg"
    r = api.run(cfg, "automated", tmp_path / "one", {"penetration": 0.2, "duration_s": 30.0})
    assert r.run_info["kind"] == "sumocfg" and r.run_info["overrides"] == [
        "penetration=0.2", "duration_s=30.0", 'condition="automated"']
    report = api.study(cfg, tmp_path / "s", {"duration_s": 30.0, "metrics.warmup_s": 5.0},
                       conditions=["automated"], workers=1, penetrations=[0, 0.2],
                       grid={"controller.kind": ["follower_stopper", "pi_saturation"]})
    assert report.is_file()
    table = api.sessions(tmp_path / "s")
    assert len(table) == 4 and (table["status"] == "ok").all()
    assert set(table["controller.kind"]) == {"follower_stopper", "pi_saturation"}
    with pytest.raises(ScenarioError, match=r"controller\.kind"):
        api.study(cfg, tmp_path / "t", grid={"controller.kind": ["nope"]})
    assert not (tmp_path / "t").exists()
