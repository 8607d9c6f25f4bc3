"""A user's haptic law as a plug-in: checked before anything runs, asked for every haptic
car at once at its rate, the paper's law written as one equal to the built-in, a softer
schedule and a force feedback that change what the foot feels, refused in one line when
it misbehaves, recorded in run.json."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from hsc_cosim import api
from hsc_cosim.models.chain import Chain
from hsc_cosim.models.driver import participant
from hsc_cosim.models.haptic_laws import Feedback, load_haptic_law
from hsc_cosim.models.plugins import PluginError, check_scenario
from hsc_cosim.models.slots import SIGNALS
from hsc_cosim.scenario.load import load_scenario, parse_set
from hsc_cosim.scenario.schema import RingScenario, ScenarioError
from tests.conftest import RING_YAML

PAPER = "examples.haptic_laws:PaperStiffness"
FORCE = "examples.haptic_laws:ForceFeedback"
ME = "tests.models.test_haptic_laws"


def plugin(*sets: str, target: str = PAPER):
    return load_scenario(
        RING_YAML,
        parse_set("haptic.kind=plugin"),
        parse_set(f"haptic.target={target}"),
        *(parse_set(s) for s in sets),
    )


def settings(target: str = PAPER, rate: str = "substep", **params) -> dict:
    return {"haptic.kind": "plugin", "haptic.target": target, "haptic.rate": rate} | (
        {"haptic.params": params} if params else {}
    )


class Broken:
    """A law that answers what ``answer`` says (a test's bad plug-ins)."""

    def __init__(self, answer: str = "nan") -> None:
        self.answer = answer

    def feedback(self, r):
        n, t = r.car.size, r.target_rad
        k = np.full(n, r.stiffness_n_per_rad)
        return {
            "nan": (t, np.full(n, np.nan)),
            "negative": (t, np.full(n, -5.0)),
            "beyond": (t + r.travel_rad, k),
            "below": (t - 1.0, k),
            "inf_force": (t, k, np.full(n, np.inf)),
            "shape": (t, np.zeros(n + 1)),
            "text": "stiff",
            "one": (t,),
        }[self.answer]


class Raises:
    def feedback(self, r):
        raise RuntimeError("my pedal law broke")


class NoMethod:
    pass


class TwoArguments:
    def feedback(self, r, extra):
        return r.target_rad, r.angle_rad


class Counted:
    """Stiffness ``K + t`` (so each call's answer is told apart); counts its calls, marks
    each car's memory and keeps whether the cars were new."""

    def __init__(self) -> None:
        self.calls = 0
        self.new: list[np.ndarray] = []

    def feedback(self, r):
        self.calls += 1
        self.new.append(r.new.copy())
        r.memory[:, 0] += 1.0
        return Feedback(r.target_rad, np.full(r.car.size, r.stiffness_n_per_rad + r.t_s))


@pytest.mark.parametrize(
    "target, needle",
    [
        ("no_such_module_xyz:Law", "cannot import no_such_module_xyz"),
        ("examples.haptic_laws:Nope", "has no Nope"),
        ("no_entry_point_law", "no installed package names a law"),
        (f"{ME}:NoMethod", "has no method feedback"),
        (f"{ME}:TwoArguments", "feedback must take one argument"),
        (f"{ME}:Raises", "feedback raised RuntimeError at t = 0 s: my pedal law broke"),
        (f"{ME}:Broken", "returned stiffness_n_per_rad nan"),
    ],
)
def test_a_bad_law_is_one_line_naming_it_before_anything_runs(target, needle):
    with pytest.raises(PluginError, match=needle) as err:
        check_scenario(plugin(target=target))
    text = str(err.value)
    assert "\n" not in text and target in text and text.startswith("haptic.target")


@pytest.mark.parametrize(
    "answer, needle",
    [
        ("nan", "stiffness_n_per_rad nan for a car"),
        ("negative", "a stiffness of -5.0 N/rad"),
        ("beyond", r"target of 0\.\d+ rad for a car \(targets lie in \[0, pedals.travel_rad"),
        ("below", "target of -0.9"),
        ("inf_force", "force_n inf"),
        ("shape", r"shape \(3,\) for 2 cars"),
        ("text", "returned str, not a Feedback"),
        ("one", "returned tuple, not a Feedback"),
    ],
)
def test_every_value_out_of_physical_range_is_named(answer, needle):
    with pytest.raises(PluginError, match=needle):
        check_scenario(plugin(f'haptic.params={{"answer": "{answer}"}}', target=f"{ME}:Broken"))


def test_params_are_the_laws_keyword_arguments():
    assert load_haptic_law(PAPER, {"kh_release_n_per_rad2": 50.0}).kh_release == 50.0
    with pytest.raises(PluginError, match=r"building it with haptic\.params"):
        load_haptic_law(PAPER, {"no_such": 1.0})


def test_the_schema_wants_a_target_exactly_with_plugin():
    with pytest.raises(ScenarioError, match=r"haptic\.target"):
        load_scenario(RING_YAML, parse_set("haptic.kind=plugin"))
    with pytest.raises(ScenarioError, match=r"haptic\.target"):
        load_scenario(RING_YAML, parse_set(f"haptic.target={PAPER}"))
    with pytest.raises(ScenarioError, match=r"haptic\.params"):
        load_scenario(RING_YAML, parse_set('haptic.params={"kh_press_n_per_rad2": 1.0}'))


def test_the_command_line_refuses_a_bad_law_with_one_line_before_anything_is_written(
    tmp_path, capsys
):
    from hsc_cosim.cli import main

    out = tmp_path / "r"
    args = ["run", str(RING_YAML), "--condition", "haptic", "--out", str(out)]
    bad = ["--set", "haptic.kind=plugin", "--set", f"haptic.target={ME}:Raises"]
    assert main([*args, *bad]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"{ME}:Raises" in err and "my pedal law broke" in err
    assert not out.exists()


def chains(rate: str, n: int = 2, target: str = f"{ME}:Counted") -> tuple[Chain, list[int]]:
    scn = RingScenario(haptic={"kind": "plugin", "target": target, "rate": rate})
    ch = Chain(scn, n + 1)
    for i in range(n):
        p = participant(scn.population, i + 1)
        ch.activate(i, "driver", 4.0, True, True, p, np.random.default_rng(i), 7.0)
    ch.activate(n, "automated", 4.0)  # no haptic pedal: the law does not see it
    return ch, list(range(n))


@pytest.mark.parametrize("rate, calls", [("step", 1), ("substep", 5)])
def test_the_law_is_asked_for_every_haptic_car_at_once_at_its_rate(rate, calls):
    ch, cars = chains(rate)
    gap, lead = np.full(3, 12.0), np.full(3, 4.0)
    ch.step(0.0, gap, lead)
    law = ch.haptic_law
    assert law.calls == calls and all(len(new) == len(cars) for new in law.new)
    # held through the step at the step rate: the last sub-step felt the first call's answer
    last_call_t = 0.0 if rate == "step" else 4 * ch.dt_s
    stiffness = ch.slots["accelerator_stiffness_n_per_rad"]
    assert stiffness[cars] == pytest.approx(100.0 + last_call_t) and np.isnan(stiffness[2])
    ch.step(0.1, gap, lead)
    assert law.calls == 2 * calls
    assert law.new[0].all() and not law.new[-1].any()  # seated since the last call: new
    assert (ch.haptic_memory[cars, 0] == 2 * calls).all()
    p = participant(RingScenario().population, 9)
    ch.activate(0, "driver", 4.0, True, True, p, np.random.default_rng(9), 7.0)
    assert ch.haptic_memory[0, 0] == 0.0  # seated afresh: its memory is zeroed
    ch.step(0.2, gap, lead)
    assert law.new[-calls].tolist() == [True, False]


def test_without_a_haptic_car_the_law_is_never_asked():
    scn = RingScenario(haptic={"kind": "plugin", "target": f"{ME}:Raises"})
    ch = Chain(scn, 1)
    ch.activate(0, "automated", 4.0)
    ch.step(0.0, np.array([12.0]), np.array([4.0]))  # no error: nobody feels the pedal
    assert not ch.python_laws


def test_the_paper_law_as_a_plugin_equals_the_built_in_over_many_cars():
    """Haptic drivers and a haptic pedal input (a live or recorded pedal) side by side,
    one passive driver, through 300 steps: every signal within 1e-9."""
    built = RingScenario()
    mine = RingScenario(haptic={"kind": "plugin", "target": PAPER, "rate": "substep"})
    a, b = Chain(built, 4), Chain(mine, 4)
    for ch in (a, b):
        for i, haptic in enumerate((True, True, False)):
            p = participant(built.population, i + 1)
            ch.activate(i, "driver", 3.0, haptic, True, p, np.random.default_rng([5, i]), 7.0)
        ch.activate(3, "external", 3.0, haptic=True)
    rng = np.random.default_rng(3)
    gap, lead = np.full(4, 14.0), np.full(4, 4.0)
    stiffened = 0
    for k in range(300):
        lead = np.clip(lead + rng.normal(0, 0.4, 4), 0, 8)
        for ch in (a, b):
            ch.ext[3] = (0.3 + 0.2 * np.sin(k / 20.0), 0.0)
            ch.step(k * 0.1, gap, lead)
        for name in SIGNALS:
            assert np.allclose(a.slots[name], b.slots[name], rtol=0, atol=1e-9, equal_nan=True), (
                k,
                name,
            )
        stiffened += int((a.accelerator_stiffness_n_per_rad[[0, 1, 3]] > 100.0).sum())
        gap = np.maximum(gap + (lead - a.speed_mps) * 0.1, 0.5)
    assert stiffened > 50  # the feedback acted: the comparison is not of passive pedals


def ego(path):
    import pandas as pd

    return pd.read_parquet(path / "ego.parquet")


@pytest.fixture(scope="module")
def built_in(tmp_path_factory):
    out = tmp_path_factory.mktemp("haptic") / "built_in"
    api.run(RING_YAML, "haptic", out, {"duration_s": 120.0})
    return ego(out)


@pytest.mark.sumo
def test_the_paper_law_as_a_plugin_drives_the_ring_as_the_built_in(built_in, tmp_path):
    r = api.run(RING_YAML, "haptic", tmp_path / "p", {"duration_s": 120.0, **settings()})
    mine = ego(tmp_path / "p")
    assert len(mine) == len(built_in) > 1000
    for c in ("speed_mps", "accelerator", "accelerator_stiffness_n_per_rad", "accelerator_force_n"):
        assert np.abs(mine[c] - built_in[c]).max() <= 1e-9, c
    assert (built_in["accelerator_stiffness_n_per_rad"] != 100.0).mean() > 0.5  # it acted
    law = json.loads((tmp_path / "p" / "run.json").read_text())["haptic_plugin"]
    assert law["target"] == PAPER and law["module"] == "examples.haptic_laws"
    assert len(law["source_sha256"]) == 16 and r.run_info["kernel"]


@pytest.mark.sumo
def test_a_softer_schedule_lowers_the_force_felt_and_changes_the_drive(built_in, tmp_path):
    """No stiffening above the target (``K_h`` 0 for release): the foot never meets more
    than the passive pedal's force there, where the paper's pedal pushes it back."""
    soft = settings(kh_release_n_per_rad2=0.0)
    api.run(RING_YAML, "haptic", tmp_path / "s", {"duration_s": 120.0, **soft})
    mine = ego(tmp_path / "s")
    k = 100.0
    assert built_in["accelerator_stiffness_n_per_rad"].max() > k + 10.0
    assert mine["accelerator_stiffness_n_per_rad"].max() <= k
    extra = built_in["accelerator_force_n"] - k * 0.3 * built_in["accelerator"]
    assert (
        extra.max() > 0.5  # the built-in pushes the foot back above the target
        and (mine["accelerator_force_n"] <= k * 0.3 * mine["accelerator"] + 1e-9).all()
    )
    assert np.abs(mine["accelerator"] - built_in["accelerator"]).max() > 0.01  # another trace


@pytest.mark.sumo
def test_a_force_feedback_pushes_the_foot_back(built_in, tmp_path):
    api.run(RING_YAML, "haptic", tmp_path / "f", {"duration_s": 120.0, **settings(FORCE)})
    mine = ego(tmp_path / "f")
    assert (mine["accelerator_stiffness_n_per_rad"] == 100.0).all()  # the passive spring
    added = mine["accelerator_force_n"] - 100.0 * 0.3 * mine["accelerator"]
    assert added.min() >= -1e-9 and 1.0 < added.max() <= 10.0 + 1e-9  # ForceFeedback's cap
    assert np.abs(mine["speed_mps"] - built_in["speed_mps"]).max() > 0.1


@pytest.mark.sumo
def test_a_law_that_breaks_mid_session_fails_it_with_the_reason_and_keeps_the_record(tmp_path):
    import tests.models.test_haptic_laws as me

    class Late:
        def feedback(self, r):
            k = np.full(r.car.size, -1.0 if r.t_s > 10.0 else r.stiffness_n_per_rad)
            return r.target_rad, k

    me.Late = Late  # importable by module path for the session
    from hsc_cosim.session.record import SessionError

    with pytest.raises(SessionError, match=r"a stiffness of -1\.0 N/rad"):
        api.run(RING_YAML, "haptic", tmp_path / "r", {"duration_s": 60.0, **settings(f"{ME}:Late")})
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["ended_by"] == "error" and "-1.0 N/rad" in info["error"]
    assert re.search(r"\(t = 10\.0\d* s\)$", info["error"]) and info["steps"] >= 100


@pytest.mark.sumo
def test_on_an_open_road_every_haptic_driver_feels_the_plugin_as_the_built_in(tmp_path):
    """The open road's equipped cars (synthetic participants on haptic pedals, one chain
    of many slots, cars entering and leaving): the paper's law as a plug-in at its rate
    gives the built-in's trajectories."""
    import pandas as pd

    from hsc_cosim.scenario.open_road import HighwayScenario
    from hsc_cosim.session.open_road import run_open_road_session

    road = {
        "duration_s": 90.0,
        "penetration": 0.2,
        "condition": "haptic",
        "network": {"length_m": 1500.0, "ramp_at_m": 600.0},
        "jam_trigger": {"time_s": 40.0, "position_m": 1200.0},
    }
    law = {"kind": "plugin", "target": PAPER, "rate": "substep"}
    a = run_open_road_session(HighwayScenario(**road), tmp_path / "a")
    b = run_open_road_session(HighwayScenario(**road, haptic=law), tmp_path / "b")
    assert b.run_info["haptic_plugin"]["target"] == PAPER
    assert b.run_info["equipped_inserted"] == a.run_info["equipped_inserted"] > 10
    x = pd.read_parquet(tmp_path / "a" / "trajectories.parquet")
    y = pd.read_parquet(tmp_path / "b" / "trajectories.parquet")
    assert len(x) == len(y) and (x["veh_id"] == y["veh_id"]).all()
    assert np.abs(x["speed_mps"] - y["speed_mps"]).max() == 0.0, "not as the built-in"
