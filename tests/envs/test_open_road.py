"""``OpenRoadCars``: every equipped car of an open road under one shared policy (real SUMO)."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from hsc_cosim.envs.open_road import OpenRoadCars
from hsc_cosim.envs.ring import AGENT_LAW
from hsc_cosim.scenario.load import load_scenario, settings_overrides
from hsc_cosim.session.open_road import run_open_road_session
from hsc_cosim.sumo.bridge import SumoBridge
from tests.conftest import ROOT

pytestmark = pytest.mark.sumo

HIGHWAY = ROOT / "scenarios" / "highway.yaml"
SHORT = {  # a 1 km road: cars enter at its start and leave at its end within the minute
    "duration_s": 60.0,
    "penetration": 0.3,
    "network.length_m": 1000.0,
    "network.ramp_at_m": 400.0,
    "jam_trigger.enabled": False,
}


def test_rows_follow_the_cars_that_enter_and_leave():
    env = OpenRoadCars(HIGHWAY, SHORT, decision_steps=10)
    try:
        obs, info = env.reset(seed=4)
        assert obs.shape == (len(info["ids"]), 4)
        seen, gone, steps = set(info["ids"]), set(), 0
        truncated = False
        while not truncated:
            speeds = np.clip((obs[:, 0] - 4.0) / 1.5, 0.0, obs[:, 3])
            obs, rewards, done, truncated, info = env.step(speeds)
            steps += 1
            assert rewards.shape == done.shape == (len(info["actors"]),)
            assert obs.shape == (len(info["ids"]), 4)
            assert np.isfinite(rewards).all() and (rewards <= 0).all()
            gone |= {v for v, d in zip(info["actors"], done, strict=True) if d}
            assert not gone & set(info["ids"])  # a car that left has no row
            seen |= set(info["ids"])
        assert steps == 60  # 599 SUMO steps, 10 a decision, the last one shorter
        assert len(seen) > 20 and len(gone) > 5
        with pytest.raises(RuntimeError, match="reset"):
            env.step(speeds)  # the session has ended
        obs, info = env.reset(seed=4)
        with pytest.raises(ValueError, match="one row a car"):
            env.step(np.zeros(len(info["ids"]) + 1))
    finally:
        env.close()
    assert not SumoBridge.simulation_loaded()


def test_the_cars_drive_as_in_the_open_road_session(tmp_path):
    """A constant command through the interface moves every equipped car as the session
    whose plug-in law commands it once per SUMO step (SUMO's FCD, 32-bit floats)."""
    law = {"controller.kind": "plugin", "controller.target": AGENT_LAW}
    settings = {**SHORT, "duration_s": 30.0, "seed": 4}
    params = {"controller.params": {"speed_mps": 12.0}, "condition": "automated"}
    every_step = {"output.recording": "all"}  # the session's FCD every step, as the interface
    scn = load_scenario(HIGHWAY, *settings_overrides({**settings, **law, **params, **every_step}))
    run_open_road_session(scn, tmp_path / "run")
    fcd = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pandas()
    fcd = fcd[fcd["is_ego"]].set_index(["t_s", "veh_id"])["speed_mps"]
    env = OpenRoadCars(HIGHWAY, {**SHORT, "duration_s": 30.0})
    compared = 0
    try:
        obs, info = env.reset(seed=4)
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(np.full(len(info["ids"]), 12.0))
            for vid, speed in zip(info["ids"], obs[:, 1], strict=True):
                key = (round(info["t_s"], 6), vid)
                recorded = fcd.get(key)
                if recorded is not None:
                    assert np.float32(speed) == recorded, key
                    compared += 1
    finally:
        env.close()
    assert compared > 1000


def test_pedals_drive_every_car():
    env = OpenRoadCars(HIGHWAY, {**SHORT, "duration_s": 10.0}, action="pedals")
    try:
        obs, info = env.reset(seed=4)
        for _ in range(40):
            obs, _, _, _, info = env.step(np.tile([0.0, 0.4], (len(obs), 1)))
        braking = info["terms"]["braking"]
        assert len(braking) > 0 and (braking > 0).all()
    finally:
        env.close()
