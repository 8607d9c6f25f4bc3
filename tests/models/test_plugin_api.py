"""A law given as a class or an instance through the API and the step listener, a law
that hangs, and a hostile law against the safety layer."""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd
import pytest

from hsc_cosim import api
from hsc_cosim.cli import main
from hsc_cosim.models.plugins import PluginError, importable
from hsc_cosim.session.record import SessionError
from tests.conftest import RING_YAML, ROOT
from tests.session.test_session_end import EARLY, road_config

SHORT = {"duration_s": 30.0}
HIGHWAY_YAML = ROOT / "scenarios" / "highway.yaml"


class Counting:
    """A law that holds every car at ``fraction`` of U and counts its calls (its state)."""

    def __init__(self, fraction: float = 0.5) -> None:
        self.fraction, self.calls, self.cars = fraction, 0, 0

    def target_speeds(self, r):
        self.calls += 1
        self.cars = max(self.cars, len(r.car))
        return self.fraction * r.speed_limit_mps


class Hangs:
    """A law that stops answering from ``after_s`` on: a loop, a sleep, or a sleep whose
    errors it swallows."""

    def __init__(self, after_s: float = 5.0, how: str = "loop") -> None:
        self.after_s, self.how = after_s, how

    def target_speeds(self, r):
        while r.t_s >= self.after_s:
            try:
                if self.how in ("sleep", "swallow"):
                    time.sleep(3600)
            except Exception:
                if self.how != "swallow":
                    raise
        return r.speed_limit_mps


class Hostile:
    """A law that always asks for far more than any car can drive safely."""

    def target_speeds(self, r):
        return np.full(len(r.car), 1000.0)


@pytest.mark.sumo
def test_an_instance_through_the_api_keeps_its_state_and_is_recorded(tmp_path):
    law = Counting(0.6)
    r = api.run(RING_YAML, "automated", tmp_path / "i", SHORT, law=law)
    assert law.calls == r.run_info["steps"] and law.cars == 1  # once a step, the one ego
    info = json.loads((tmp_path / "i" / "run.json").read_text())
    assert info["controller_plugin"]["target"].endswith("test_plugin_api:Counting")
    assert info["controller_plugin"]["source_sha256"]
    assert info["controller_plugin"]["given"] == "instance"
    assert 0.0 < info["takeover_s"] <= 30.0  # held at 0.6 U into the jam: taken over
    assert 'controller.kind="plugin"' in info["overrides"]


@pytest.mark.sumo
def test_run_json_says_when_the_supervisor_took_over(tmp_path):
    r = api.run(RING_YAML, "automated", tmp_path / "fs", {**SHORT, "failure.enabled": False})
    assert r.run_info["takeover_s"] is None  # the FollowerStopper never alarms them
    r = api.run(RING_YAML, "haptic", tmp_path / "h", SHORT)
    assert "takeover_s" not in r.run_info  # nobody supervises: the participant drives


@pytest.mark.sumo
def test_a_class_through_the_api_is_built_with_the_params_and_drives_by_them(tmp_path):
    api.run(
        RING_YAML,
        "automated",
        tmp_path / "s",
        {**SHORT, "controller.params.fraction": 0.3},
        law=Counting,
    )
    api.run(
        RING_YAML,
        "automated",
        tmp_path / "f",
        {**SHORT, "controller.params.fraction": 0.6},
        law=Counting,
    )
    assert mean_speed_mps(tmp_path / "s") < mean_speed_mps(tmp_path / "f")


def test_an_instance_with_params_and_a_law_without_its_method_are_refused(tmp_path):
    with pytest.raises(PluginError, match=r"an instance takes no controller\.params"):
        api.run(
            RING_YAML,
            "automated",
            tmp_path / "x",
            {"controller.params.fraction": 0.3},
            law=Counting(),
        )
    with pytest.raises(PluginError, match="has no method target_speeds"):
        api.run(RING_YAML, "automated", tmp_path / "y", law=object())
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_a_study_takes_only_a_class_its_workers_can_import(tmp_path):
    class Local(Counting):
        pass

    with pytest.raises(PluginError, match="a study's workers import it by its module path"):
        importable(Local)
    assert importable(Counting).endswith("test_plugin_api:Counting")


@pytest.mark.sumo
def test_a_step_listener_drives_its_cars_by_a_given_instance(tmp_path):
    import libsumo

    from hsc_cosim.session.listener import EquippedCars

    cfg = road_config(tmp_path / "mine", EARLY)
    law = Counting(0.5)
    libsumo.start(["sumo", "-c", str(cfg), "--no-step-log", "true"])
    try:
        cars = EquippedCars(
            cfg, tmp_path / "run", {"penetration": 1.0, "metrics.warmup_s": 0.0}, law=law
        )
        libsumo.addStepListener(cars)
        for _ in range(150):
            libsumo.simulationStep()
        cars.close()
    finally:
        libsumo.close()
    assert law.calls > 100 and law.cars >= 2
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["controller_plugin"]["target"].endswith("test_plugin_api:Counting")


@pytest.mark.sumo
@pytest.mark.parametrize("how", ["loop", "sleep", "swallow"])
def test_a_law_that_hangs_mid_session_fails_it_with_the_reason(how, tmp_path):
    with pytest.raises(SessionError, match=r"did not answer within 0\.5 s"):
        api.run(
            RING_YAML,
            "automated",
            tmp_path / "h",
            {**SHORT, "controller.timeout_s": 0.5, "controller.params.how": how},
            law=Hangs,
        )
    info = json.loads((tmp_path / "h" / "run.json").read_text())
    assert info["ended_by"] == "error" and "did not answer" in info["error"]
    assert (tmp_path / "h" / "ego.parquet").exists()  # what was recorded is kept


def test_a_law_that_hangs_at_once_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "never"
    code = main(
        [
            "run",
            str(RING_YAML),
            "--set",
            "controller.kind=plugin",
            "--set",
            "controller.target=tests.models.test_plugin_api:Hangs",
            "--set",
            "controller.params.after_s=0",
            "--set",
            "controller.timeout_s=0.3",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "did not answer within 0.3 s" in err[0]
    assert not out.exists()


@pytest.mark.sumo
def test_with_the_safety_layer_no_command_drives_a_car_into_its_leader(tmp_path):
    """On the highway every equipped car asks for 1000 m/s: without the safety layer they
    drive into their leaders (so the test can fail), with it none does."""
    short = {"duration_s": 120.0}
    off = api.run(
        HIGHWAY_YAML,
        None,
        tmp_path / "off",
        {**short, "controller.safety_decel_mps2": 0.0},
        law=Hostile,
    )
    assert len(off.run_info["ego_contacts"]) >= 3 and off.run_info["sumo_collisions"]
    rows = pd.read_parquet(off.out_dir / "trajectories.parquet", columns=["veh_id", "is_ego"])
    ego = rows.groupby("veh_id")["is_ego"].first()  # each collider flagged as its rows are
    flags = {(c["collider"], c["collider_equipped"]) for c in off.run_info["sumo_collisions"]}
    assert flags == {(v, bool(ego[v])) for v, _ in flags} and any(e for _, e in flags)
    on = api.run(
        HIGHWAY_YAML,
        None,
        tmp_path / "on",
        {**short, "controller.safety_decel_mps2": 3.0},
        law=Hostile,
    )
    assert on.run_info["ego_contacts"] == [] and on.run_info["sumo_collisions"] == []


@pytest.mark.sumo
def test_the_rings_ego_under_a_hostile_law_keeps_its_gap_with_the_safety_layer(tmp_path):
    hostile = {"duration_s": 120.0, "failure.enabled": False, "controller.safety_decel_mps2": 3.0}
    r = api.run(RING_YAML, "haptic", tmp_path / "on", hostile, law=Hostile)
    assert r.run_info["ego_contacts"] == [] and min_gap_m(tmp_path / "on") > 0.0


def ego_column(run, column: str) -> np.ndarray:
    import pyarrow.parquet as pq

    return pq.read_table(run / "ego.parquet", columns=[column])[0].to_numpy()


def min_gap_m(run) -> float:
    return float(np.nanmin(ego_column(run, "gap_m")))


def mean_speed_mps(run) -> float:
    return float(np.nanmean(ego_column(run, "speed_mps")))


class HapticHangs:
    """A haptic law that stops answering from ``after_s`` on."""

    def __init__(self, after_s: float = 5.0) -> None:
        self.after_s = after_s

    def feedback(self, r):
        while r.t_s >= self.after_s:
            time.sleep(3600)
        from hsc_cosim.models.haptic_laws import Feedback

        return Feedback(r.target_rad, np.full(len(r.car), r.stiffness_n_per_rad))


HAPTIC_HANGS = {
    "haptic.kind": "plugin",
    "haptic.target": "tests.models.test_plugin_api:HapticHangs",
    "haptic.timeout_s": 0.5,
}


@pytest.mark.sumo
def test_a_haptic_law_that_hangs_mid_session_fails_it_with_the_reason(tmp_path):
    with pytest.raises(SessionError, match=r"feedback did not answer within 0\.5 s"):
        api.run(RING_YAML, "haptic", tmp_path / "h", {**SHORT, **HAPTIC_HANGS})
    info = json.loads((tmp_path / "h" / "run.json").read_text())
    assert info["ended_by"] == "error" and "haptic.timeout_s" in info["error"]


def test_a_haptic_law_that_hangs_at_once_is_refused_before_anything_runs(tmp_path):
    from hsc_cosim.models.plugins import check_scenario

    scn, _ = api.scenario(RING_YAML, {**HAPTIC_HANGS, "haptic.params.after_s": 0.0})
    with pytest.raises(PluginError, match=r"feedback did not answer within 0\.5 s") as err:
        check_scenario(scn)
    assert "\n" not in str(err.value)
