"""Ring-v0 in parallel processes: ``gymnasium.vector.AsyncVectorEnv``, two spawned
workers, each its own libsumo (real SUMO)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hsc_cosim.envs  # noqa: F401 (registers Ring-v0)
from hsc_cosim.envs.ring import RingEnv

pytestmark = pytest.mark.sumo

SHORT = {"duration_s": 2.0}  # 19 SUMO steps an episode


def test_two_spawned_workers_step_the_episodes_one_process_steps():
    vec = gym.make_vec(
        "hsc_cosim/Ring-v0",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        settings=SHORT,
        decision_steps=2,
    )
    try:
        obs, _ = vec.reset(seed=[3, 4])
        rows = [obs]
        ended = np.zeros(2, dtype=bool)
        for _ in range(12):  # past the end: each worker resets by itself
            obs, _, _, truncated, _ = vec.step(np.array([[4.0], [2.0]]))
            ended |= truncated
            rows.append(obs)
    finally:
        vec.close()
    assert ended.all()
    for i, (seed, speed) in enumerate(((3, 4.0), (4, 2.0))):
        env = RingEnv(settings=SHORT, decision_steps=2)
        try:
            alone = [env.reset(seed=seed)[0]]
            for _ in range(10):  # the 19 steps of the episode
                alone.append(env.step(np.array([speed]))[0])
        finally:
            env.close()
        assert np.array_equal(np.array(rows[:11])[:, i], np.array(alone))
