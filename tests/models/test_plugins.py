"""A user's target-speed law as a plug-in: found by module path, checked before anything
runs, equal to the built-in FollowerStopper at the built-in's rate, refused in one line
when it misbehaves, recorded in run.json."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hsc_cosim import api
from hsc_cosim.models.plugins import PluginError, check_scenario, load_law
from hsc_cosim.scenario.load import load_scenario, parse_set
from tests.conftest import RING_YAML

FS = "examples.laws:VectorFollowerStopper"


def plugin(*sets: str, target: str = FS):
    return load_scenario(
        RING_YAML,
        parse_set("controller.kind=plugin"),
        parse_set(f"controller.target={target}"),
        *(parse_set(s) for s in sets),
    )


class Broken:
    """A law that answers what ``answer`` says (a test's bad plug-ins)."""

    def __init__(self, answer: str = "nan") -> None:
        self.answer = answer

    def target_speeds(self, r):
        n = len(r.car)
        return {
            "nan": np.full(n, np.nan),
            "inf": np.full(n, np.inf),
            "negative": np.full(n, -1.0),
            "shape": np.zeros(n + 1),
            "text": "fast",
        }[self.answer]


class Raises:
    def target_speeds(self, r):
        raise RuntimeError("my law broke")


class NoMethod:
    pass


class TwoArguments:
    def target_speeds(self, r, extra):
        return r.speed_mps


@pytest.mark.parametrize(
    "target, needle",
    [
        ("no_such_module_xyz:Law", "cannot import no_such_module_xyz"),
        ("examples.laws:Nope", "has no Nope"),
        ("no_entry_point_law", "no installed package names a law"),
        ("tests.models.test_plugins:NoMethod", "has no method target_speeds"),
        ("tests.models.test_plugins:TwoArguments", "must take one argument"),
        ("tests.models.test_plugins:Raises", "raised RuntimeError: my law broke"),
        ("tests.models.test_plugins:Broken", "returned nan m/s"),
    ],
)
def test_a_bad_law_is_one_line_naming_it_before_anything_runs(target, needle, tmp_path):
    scn = plugin(target=target)
    with pytest.raises(PluginError, match=needle) as err:
        check_scenario(scn)
    assert "\n" not in str(err.value) and target in str(err.value)


@pytest.mark.parametrize("answer", ["nan", "inf", "negative", "shape", "text"])
def test_every_bad_answer_is_named(answer):
    with pytest.raises(PluginError, match="target_speeds returned"):
        check_scenario(
            plugin(
                f'controller.params={{"answer": "{answer}"}}',
                target="tests.models.test_plugins:Broken",
            )
        )


def test_params_are_the_laws_keyword_arguments():
    law = load_law(FS, {"dx0_1_m": 3.0})
    assert law.dx0[0] == 3.0
    with pytest.raises(PluginError, match=r"building it with controller\.params"):
        load_law(FS, {"no_such": 1.0})


def test_the_schema_wants_a_target_exactly_with_plugin():
    from hsc_cosim.scenario.schema import ScenarioError

    with pytest.raises(ScenarioError, match=r"controller\.target"):
        load_scenario(RING_YAML, parse_set("controller.kind=plugin"))
    with pytest.raises(ScenarioError, match=r"controller\.target"):
        load_scenario(RING_YAML, parse_set(f"controller.target={FS}"))


@pytest.mark.sumo
@pytest.mark.parametrize("condition", ["automated", "haptic"])
def test_the_follower_stopper_as_a_plugin_drives_as_the_built_in(condition, tmp_path):
    short = {"duration_s": 120.0}
    built_in = api.run(RING_YAML, condition, tmp_path / "b", short)
    mine = api.run(
        RING_YAML,
        condition,
        tmp_path / "p",
        {
            **short,
            "controller.kind": "plugin",
            "controller.target": FS,
            "controller.rate": "substep",
        },
    )
    import pyarrow.parquet as pq

    a = pq.read_table(tmp_path / "b" / "ego.parquet").to_pandas()
    b = pq.read_table(tmp_path / "p" / "ego.parquet").to_pandas()
    assert len(a) == len(b) > 100
    assert np.abs(a["speed_mps"] - b["speed_mps"]).max() <= 1e-9
    assert np.abs(a["v_cmd_mps"] - b["v_cmd_mps"]).max() <= 1e-9
    info = json.loads((tmp_path / "p" / "run.json").read_text())
    law = info["controller_plugin"]
    assert law["target"] == FS and law["module"] == "examples.laws"
    assert (
        len(law["source_sha256"]) == 16
        and mine.run_info["ended_by"] == built_in.run_info["ended_by"]
    )


@pytest.mark.sumo
def test_a_law_that_breaks_mid_session_fails_it_with_the_reason_and_keeps_the_record(tmp_path):
    import tests.models.test_plugins as me

    class Late:
        def target_speeds(self, r):
            if r.t_s > 10.0:
                return np.full(len(r.car), np.nan)
            return r.speed_limit_mps

    me.Late = Late  # importable by module path for the session
    from hsc_cosim.session.record import SessionError

    with pytest.raises(SessionError, match="returned nan m/s"):
        api.run(
            RING_YAML,
            "automated",
            tmp_path / "r",
            {
                "duration_s": 60.0,
                "controller.kind": "plugin",
                "controller.target": "tests.models.test_plugins:Late",
            },
        )
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["ended_by"] == "error" and "returned nan" in info["error"]
