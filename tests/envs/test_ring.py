"""``hsc_cosim/Ring-v0``: the ring session stepped by an agent (real SUMO, short episodes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest
from gymnasium.utils.env_checker import check_env

import hsc_cosim.envs  # noqa: F401 (registers Ring-v0)
from hsc_cosim.envs.ring import AGENT_LAW, OneSimulationPerProcess, RingEnv, ring_scenario
from hsc_cosim.scenario.schema import ScenarioError
from hsc_cosim.session.ring import run_session
from hsc_cosim.sumo.bridge import SumoBridge

pytestmark = pytest.mark.sumo

SHORT = {"duration_s": 20.0}  # 199 SUMO steps an episode


def follow(obs: np.ndarray) -> np.ndarray:
    """A plain policy of the observation: a time gap of 1.5 s behind the leader."""
    return np.array([min(max((obs[0] - 4.0) / 1.5, 0.0), obs[3])])


def episode(env, seed: int, policy=follow, steps: int | None = None) -> dict:
    """Every observation, reward and flag of one episode (or its first ``steps``)."""
    obs, _ = env.reset(seed=seed)
    seen = {"obs": [obs], "reward": [], "flags": []}
    n = 0
    while steps is None or n < steps:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        seen["obs"].append(obs)
        seen["reward"].append(reward)
        seen["flags"].append((terminated, truncated))
        n += 1
        if terminated or truncated:
            break
    seen["info"] = info
    return seen


@pytest.fixture
def made():
    """Environments made by a test, closed after it (libsumo: one simulation a process)."""
    envs = []

    def make(*args, **kwargs):
        env = gym.make(*args, **kwargs)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()
    assert not SumoBridge.simulation_loaded()


@pytest.mark.parametrize("action", ["speed", "pedals"])
def test_check_env_passes(made, action):
    env = made("hsc_cosim/Ring-v0", settings=SHORT, action=action)
    check_env(env.unwrapped)


def test_same_seed_same_episode_bit_for_bit_and_seeds_differ(made):
    env = made("hsc_cosim/Ring-v0", settings=SHORT)
    a, b = episode(env, 5), episode(env, 5)
    assert np.array_equal(np.array(a["obs"]), np.array(b["obs"]))
    assert a["reward"] == b["reward"] and a["flags"] == b["flags"]
    assert a["flags"][-1] == (False, True)  # the session's end truncates
    c = episode(env, 6, steps=50)
    assert not np.array_equal(np.array(a["obs"][:51]), np.array(c["obs"]))
    env.reset(seed=5)  # reset() without a seed: the next traffic from the seeded generator
    first = env.reset()[1]["traffic_seed"]
    env.reset(seed=5)
    assert env.reset()[1]["traffic_seed"] == first


def test_the_env_steps_the_ring_session(tmp_path):
    """A constant target speed through the env gives the trajectories, bit for bit, of the
    ring session whose plug-in law commands it once per SUMO step."""
    law = {"controller.target": AGENT_LAW, "controller.params": {"speed_mps": 3.0}}
    scn = ring_scenario(
        None,
        {**SHORT, "seed": 7, "failure.enabled": False, "controller.kind": "plugin", **law},
    )
    run_session(scn, "automated", tmp_path / "run")
    env = RingEnv(settings=SHORT, record_dir=tmp_path / "rec")
    try:
        seen = episode(env, 7, policy=lambda obs: np.array([3.0]))
    finally:
        env.close()
    assert seen["flags"][-1] == (False, True)
    session = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pandas()
    ours = pq.read_table(tmp_path / "rec" / "episode-0000" / "trajectories.parquet").to_pandas()
    assert len(session) == len(ours) == 200 * 21
    for column in ("t_s", "s_m", "speed_mps", "accel_mps2", "gap_m"):
        assert np.array_equal(session[column].to_numpy(), ours[column].to_numpy()), column
    ego = pq.read_table(tmp_path / "rec" / "episode-0000" / "ego.parquet").to_pandas()
    assert np.array_equal(ego["v_cmd_mps"].to_numpy()[:-1], np.full(199, 3.0))


def test_the_decision_interval_holds_the_action(made):
    one = made("hsc_cosim/Ring-v0", settings=SHORT)
    five = made("hsc_cosim/Ring-v0", settings=SHORT, decision_steps=5)
    hold = lambda obs: np.array([4.0])  # noqa: E731
    a = episode(one, 3, policy=hold, steps=50)
    one.close()
    b = episode(five, 3, policy=hold, steps=10)
    assert np.array_equal(np.array(a["obs"][::5]), np.array(b["obs"]))
    assert b["info"]["t_s"] == pytest.approx(a["info"]["t_s"])
    totals = [sum(a["reward"][i : i + 5]) for i in range(0, 50, 5)]
    assert b["reward"] == pytest.approx(totals, rel=1e-12)


def test_a_contact_terminates_and_costs_the_collision_weight(made):
    env = made("hsc_cosim/Ring-v0", settings=SHORT, action="pedals", w_collision=250.0)
    seen = episode(env, 1, policy=lambda obs: np.array([1.0, 0.0]))  # full throttle
    assert seen["flags"][-1] == (True, False)
    assert seen["obs"][-1][0] <= 0.0  # the gap at the contact
    terms = seen["info"]["terms"]
    assert terms["collision"] == 1.0
    assert seen["reward"][-1] <= -250.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0, 1.0]))


def test_the_reward_is_its_named_terms_weighted(made):
    weights = dict(w_speed_spread=2.0, w_braking=3.0, w_gap=5.0, w_standing=7.0)
    env = made("hsc_cosim/Ring-v0", settings=SHORT, gap_floor_m=150.0, **weights)
    env.reset(seed=2)
    for _ in range(30):
        _, reward, _, _, info = env.step(np.array([2.0]))
    t = info["terms"]
    assert t["gap"] > 0 and t["speed_spread"] > 0  # the ego's gap is below 150 m
    expected = -(2 * t["speed_spread"] + 3 * t["braking"] + 5 * t["gap"] + 7 * t["standing"])
    assert reward == pytest.approx(expected, rel=1e-12)


def test_one_simulation_per_process_and_close_frees_it(made):
    first = made("hsc_cosim/Ring-v0", settings=SHORT)
    second = made("hsc_cosim/Ring-v0", settings=SHORT)
    first.reset(seed=1)
    with pytest.raises(OneSimulationPerProcess, match="one per process"):
        second.reset(seed=1)
    first.step(np.array([1.0]))  # the first is untouched
    first.close()
    assert not SumoBridge.simulation_loaded()
    second.reset(seed=1)
    second.close()
    first.reset(seed=1)  # a closed environment starts again


def test_recording_is_off_unless_asked(tmp_path, made):
    env = made("hsc_cosim/Ring-v0", settings=SHORT)
    env.reset(seed=1)
    files = env.unwrapped._held.tmp
    assert sorted(p.name for p in files.iterdir()) == ["ring.net.xml", "ring.rou.xml", "sumo.log"]
    env.close()
    assert not files.exists()
    rec = made("hsc_cosim/Ring-v0", settings=SHORT, record_dir=tmp_path)
    (tmp_path / "episode-0000").mkdir()  # not ours: never written into
    episode(rec, 1, steps=10)
    rec.reset(seed=2)  # the unfinished episode is written
    assert sorted(p.name for p in (tmp_path / "episode-0001").iterdir()) == [
        "ego.parquet",
        "episode.json",
        "trajectories.parquet",
    ]
    assert not any((tmp_path / "episode-0000").iterdir())


@pytest.mark.parametrize(
    ("action", "policy"),
    [("speed", follow), ("pedals", lambda obs: np.array([1.0, 0.0]))],  # full throttle
)
def test_an_episode_recorded_or_not_is_the_same_bit_for_bit(tmp_path, made, action, policy):
    """Unrecorded, a row after the first holds every speed but the odometers of the ego
    and its leader only: the same observations, rewards and end (a contact among them)."""
    lean_env = made("hsc_cosim/Ring-v0", settings=SHORT, action=action)
    lean = episode(lean_env, 3, policy)
    assert np.isnan(lean_env.unwrapped._road.dist_m[5]).sum() == 19
    lean_env.close()
    full_env = made("hsc_cosim/Ring-v0", settings=SHORT, action=action, record_dir=tmp_path)
    full = episode(full_env, 3, policy)
    assert not np.isnan(full_env.unwrapped._road.dist_m[5]).any()
    assert np.array_equal(np.array(lean["obs"]), np.array(full["obs"]))
    assert lean["reward"] == full["reward"] and lean["flags"] == full["flags"]
    assert full["flags"][-1] == ((True, False) if action == "pedals" else (False, True))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"action": "brake"}, ValueError, "action: one of speed, pedals"),
        ({"decision_steps": 0}, ValueError, "decision_steps: at least 1"),
        ({"decision_steps": 2.5}, TypeError, "decision_steps: a whole number"),
        ({"w_gap": -1.0}, ValueError, "w_gap: a finite number"),
        ({"settings": {"traffic.n_vehicle": 3}}, ScenarioError, "traffic.n_vehicle"),
        ({"settings": {"sensor.range_noise_m": 0.2}}, ScenarioError, "ideal sensor"),
    ],
)
def test_bad_arguments_are_one_line(kwargs, error, match):
    with pytest.raises(error, match=match) as err:
        RingEnv(**kwargs)
    assert "\n" not in str(err.value)


def test_make_finds_the_env_by_its_module_without_an_import():
    """Gymnasium 1.x has no entry-point plug-ins: the module-qualified id imports it."""
    code = (
        "import gymnasium as gym\n"
        "env = gym.make('hsc_cosim.envs:hsc_cosim/Ring-v0', settings={'duration_s': 1.0})\n"
        "obs, info = env.reset(seed=1)\n"
        "print(env.spec.id, obs.shape, info['traffic_seed'])\n"
        "env.close()\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parent
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["hsc_cosim/Ring-v0", "(4,)", "1"]


EPISODE = (
    "import hashlib, json, sys, numpy as np\n"
    "from hsc_cosim.envs.ring import RingEnv\n"
    "env = RingEnv(settings={'duration_s': 10.0})\n"
    "obs, info = env.reset(seed=3)\n"
    "rows = [obs]\n"
    "for i in range(99):\n"
    "    rows.append(env.step(np.array([1.0 + 0.05 * i]))[0])\n"
    "env.close()\n"
    "digest = hashlib.sha256(np.array(rows).tobytes()).hexdigest()\n"
    "print(json.dumps([info['kernel'], digest, 'numba' in sys.modules]))\n"
)


def test_ahead_of_time_and_numba_step_the_same_episode_and_a_worker_imports_no_numba():
    """A spawned worker starts without numba (the kernels compiled ahead of time by
    ``make install``), and numba's kernels give the same episode to the bit."""
    said = {}
    for jit in (False, True):
        env = os.environ | ({"HSC_COSIM_JIT": "1"} if jit else {})
        out = subprocess.run(
            [sys.executable, "-c", EPISODE], env=env, capture_output=True, text=True, check=True
        )
        said[jit] = json.loads(out.stdout.strip().splitlines()[-1])
    assert said[False][0] == "ahead of time" and said[False][2] is False
    assert said[True][0] == "numba"
    assert said[False][1] == said[True][1]
