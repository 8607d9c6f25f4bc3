"""The paper's ring as a Gymnasium environment: ``gymnasium.make("hsc_cosim/Ring-v0")``.

The ego of the ring session is the agent; SUMO drives the other cars. An episode is
the ring session of the traffic seed ``reset`` chose, stepped by the agent: each action
is held for ``decision_steps`` SUMO steps, and each SUMO step is the ring session's
(:meth:`hsc_cosim.session.ring_road.RingRoad.advance_observed`: the ring's one compiled
call of sensing, chain and record; then the ego's speed set, SUMO's step, the next row
sensed).
Two actions:

* ``speed``: the target speed ``v_cmd`` [m/s], what a controller plug-in returns
  (:mod:`hsc_cosim.models.plugins`); the rest of the chain is unchanged (the safety
  layer, the pedal controller of eq. 3, the active pedals, the powertrain).
* ``pedals``: the accelerator and brake positions (fractions of travel), straight into
  the powertrain.

The observation is what the ego's sensor reads, as a plug-in's readings:
``[gap_m, speed_mps, leader_speed_mps, speed_limit_mps]`` (the ideal sensor). The
reward: :mod:`hsc_cosim.envs.reward`. A contact ends the episode (``terminated``),
the session's end (``duration_s``) truncates it. No failure of the sensor happens and
no participant sits in the ego.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from hsc_cosim.envs.reward import RewardWeights
from hsc_cosim.models.chain import Chain, SingleCar
from hsc_cosim.scenario.load import load_scenario, set_key, settings_overrides, validate_scenario
from hsc_cosim.scenario.schema import MAX_SEED, RingScenario, ScenarioError
from hsc_cosim.session.engine import Fleet
from hsc_cosim.session.ring import ring_bridge, ring_files, session_rows
from hsc_cosim.session.ring_road import RingRoad
from hsc_cosim.storage.atomic import write_table
from hsc_cosim.sumo.bridge import SumoBridge

ACTIONS = ("speed", "pedals")
"""The action spaces: a target speed, or the pedal positions."""

OBSERVATION = ("gap_m", "speed_mps", "leader_speed_mps", "speed_limit_mps")
"""The observation's entries, in order (the ego's sensor readings)."""

MAX_SPEED_MPS = 100.0  # the observation's bound on a speed (the schema's top maxSpeed)


def check_action(action: str, decision_steps: int) -> None:
    """An environment's action kind and decision interval, or one line saying what is wrong."""
    if action not in ACTIONS:
        raise ValueError(f"action: one of {', '.join(ACTIONS)}, not {action!r}")
    if not isinstance(decision_steps, int) or isinstance(decision_steps, bool):
        raise TypeError(f"decision_steps: a whole number, not {decision_steps!r}")
    if decision_steps < 1:
        raise ValueError(f"decision_steps: at least 1, not {decision_steps}")


class OneSimulationPerProcess(RuntimeError):
    """libsumo runs one simulation per process and this process already runs one."""


class AgentSpeed:
    """The law the ``speed`` action drives through (``controller.kind: plugin``).

    The environment writes the agent's command where the chain's kernel reads a
    plug-in's command, before each step, and runs the ring's compiled step; this law
    answers the held command if the chain asks it (a plug-in's path).
    """

    def __init__(self, speed_mps: float = 0.0) -> None:
        self.speed_mps = speed_mps

    def target_speeds(self, readings) -> np.ndarray:
        return np.full(readings.gap_m.shape, self.speed_mps)


AGENT_LAW = "hsc_cosim.envs.ring:AgentSpeed"


def ring_scenario(
    scenario: str | Path | RingScenario | None, settings: Mapping[str, object] | None
) -> RingScenario:
    """The ring scenario of a file, a model or the paper's defaults, with ``settings``
    (scenario keys as ``--set`` takes them) applied and checked."""
    if scenario is None or isinstance(scenario, RingScenario):
        data = (scenario or RingScenario()).model_dump(mode="json")
        for ov in settings_overrides(settings):
            set_key(data, ov.key, ov.value)
        scn = validate_scenario(data, "scenario")
    else:
        scn = load_scenario(scenario, *settings_overrides(settings))
    if scn.kind != "ring":
        raise ScenarioError(f"{scenario}: Ring-v0 takes a ring scenario, not kind {scn.kind}")
    if scn.sensor.noisy:
        raise ScenarioError("sensor: Ring-v0 observes the ideal sensor (no sensor.* noise)")
    return scn


class _Held:
    """What an environment holds of its process: SUMO and its files (released by
    :meth:`release`, also when the environment is collected unclosed)."""

    def __init__(self) -> None:
        self.bridge: SumoBridge | None = None
        self.tmp: Path | None = None

    def stop(self) -> None:
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None

    def release(self) -> None:
        self.stop()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


class RingEnv(gym.Env):
    """The paper's ring (21 cars, R = 42 m, SUMO drives 20), its ego the agent.

    Parameters
    ----------
    scenario : path or RingScenario, optional
        The ring scenario (default: the paper's, ``scenarios/ring.yaml``'s values).
    settings : mapping, optional
        Scenario keys as ``--set`` takes them (``{"traffic.n_vehicles": 10}``).
    action : {"speed", "pedals"}
        A target speed in ``[0, controller.u_mps]`` m/s, or ``(accelerator, brake)``
        in ``[0, 1]``. Actions outside the space are clipped to it; NaN is refused.
    decision_steps : int
        SUMO steps an action is held for (the decision interval, ``decision_steps *
        step_length_s`` seconds).
    duration_s : float, optional
        The episode's length (default the scenario's ``duration_s``): it is truncated
        at its last step.
    record_dir : path, optional
        Write each episode's trajectories (``trajectories.parquet``, ``ego.parquet``,
        ``episode.json``) into ``record_dir/episode-NNNN/`` (a free number); default
        off.
    w_speed_spread, w_braking, w_gap, w_standing, w_collision, gap_floor_m : float
        The reward's weights and the gap below which the gap term counts
        (:class:`hsc_cosim.envs.reward.RewardWeights`).

    ``reset(seed=s)`` drives the traffic of the scenario's ``seed: s`` (a session of
    ``hsc-cosim run --set seed=s`` meets the same cars); ``reset()`` draws the next
    traffic seed from the environment's generator. The same seed and actions give the
    same episode, bit for bit.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (Gymnasium's convention)

    def __init__(
        self,
        scenario: str | Path | RingScenario | None = None,
        settings: Mapping[str, object] | None = None,
        *,
        action: str = "speed",
        decision_steps: int = 1,
        duration_s: float | None = None,
        record_dir: str | Path | None = None,
        w_speed_spread: float = 1.0,
        w_braking: float = 0.5,
        w_gap: float = 0.5,
        w_standing: float = 1.0,
        w_collision: float = 100.0,
        gap_floor_m: float = 2.0,
    ) -> None:
        check_action(action, decision_steps)
        self.weights = RewardWeights(
            w_speed_spread, w_braking, w_gap, w_standing, w_collision, gap_floor_m
        )
        extra: dict[str, object] = {"failure.enabled": False}
        if duration_s is not None:
            extra["duration_s"] = duration_s
        if action == "speed":
            extra |= {
                "controller.kind": "plugin",
                "controller.target": AGENT_LAW,
                "controller.params": {},
            }
        scn = ring_scenario(scenario, {**(settings or {}), **extra})
        self.scenario = scn
        self.action = action
        self.decision_steps = decision_steps
        self.record_dir = Path(record_dir) if record_dir is not None else None
        loop_m = 4.0 * math.pi * scn.network.radius_m
        self.observation_space = gym.spaces.Box(
            low=np.array([-loop_m, 0.0, 0.0, 0.0]),
            high=np.array([loop_m, MAX_SPEED_MPS, MAX_SPEED_MPS, MAX_SPEED_MPS]),
            dtype=np.float64,
        )
        if action == "speed":
            u = scn.controller.u_mps
            self.action_space = gym.spaces.Box(0.0, u, shape=(1,), dtype=np.float64)
        else:
            self.action_space = gym.spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float64)
        self._held = _Held()
        self._finalizer = weakref.finalize(self, _Held.release, self._held)
        self._road: RingRoad | None = None
        self._ring = None
        self._episode: dict[str, Any] | None = None
        self._standstill_mps = scn.metrics.standstill_speed_mps
        self._u_mps, self._dt_s = scn.controller.u_mps, scn.step_length_s
        w = self.weights
        self._speed_action = action == "speed"
        self._w = (w.speed_spread, w.braking, w.gap, w.standing, w.collision)
        self._out = np.zeros(5)  # the sensed row: gap, speed, leader's, spread, standing

    # the episode ------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: SUMO restarts on the ring with the traffic of ``seed``."""
        super().reset(seed=seed)
        self._end_episode("reset")
        if seed is not None:
            if not 0 <= seed <= MAX_SEED:
                raise ValueError(f"seed: a traffic seed from 0 to {MAX_SEED}, not {seed}")
            traffic_seed = int(seed)
        else:
            traffic_seed = int(self.np_random.integers(0, MAX_SEED, endpoint=True))
        self._start(traffic_seed)
        info = {"t_s": self._t, "traffic_seed": traffic_seed, "kernel": self._road.kernel}
        return self._observe(), info

    def _start(self, traffic_seed: int) -> None:
        """SUMO on the ring of ``traffic_seed``, the ego's chain seated, row 0 sensed."""
        held = self._held
        held.stop()  # this environment's own simulation of the last episode
        if SumoBridge.simulation_loaded():
            raise OneSimulationPerProcess(
                "Ring-v0: this process already runs a SUMO simulation (libsumo runs one per "
                "process: another environment not closed, or a session); close it, or run "
                "each environment in a process of its own (gymnasium.vector.AsyncVectorEnv)"
            )
        if held.tmp is None:
            held.tmp = Path(tempfile.mkdtemp(prefix="hsc-cosim-env-"))
        scn = self.scenario.model_copy(update={"seed": traffic_seed})
        sumo_dir = held.tmp
        self._ring, placement = ring_files(scn, sumo_dir, False, self._ring)
        chain = Chain(scn, 1)
        if self.action == "speed":
            chain.activate(0, "automated")
            chain.law = None  # the agent is the law: step() writes its command
        else:
            chain.activate(0, "external", controller=False)
        car = SingleCar(chain)
        fleet = Fleet(chain, car)
        held.bridge = ring_bridge(scn, self._ring, sumo_dir, False)
        n_rows = session_rows(scn, None)
        self._road = road = RingRoad(
            scn,
            self._ring,
            placement.veh_ids,
            held.bridge,
            fleet,
            n_rows,
            self.record_dir is not None,
        )
        self._fleet, self._chain = fleet, chain
        # views of the ego's slot: the kernel reads a plug-in's command, the brake pedal
        self._law_cmd, self._brake = chain.slots["law_cmd_mps"], chain.slots["brake"]
        self._last = n_rows - 1
        self._k, self._t = 0, held.bridge.time_s()
        road.observe(0, self._t, fleet, self._standstill_mps, self._out)
        self._episode = {"traffic_seed": traffic_seed, "return": 0.0, "ended_by": None}

    def _observe(self) -> np.ndarray:
        o = self._out
        return np.array([o[0], o[1], o[2], self._u_mps])

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for ``decision_steps`` SUMO steps (fewer at a contact or the
        session's end); return the observation after them, the reward over them, whether
        a contact ended the episode, whether its end did, and ``info`` (``t_s``,
        ``terms``: each reward term integrated over the steps)."""
        ep = self._episode
        if ep is None or ep["ended_by"] is not None:
            raise RuntimeError("Ring-v0: call reset() before step() (and after an episode ends)")
        self._command(action)
        obs, terms, ended = self._advance()
        w_spread, w_braking, w_gap, w_standing, w_collision = self._w
        reward = -(
            w_spread * terms["speed_spread"]
            + w_braking * terms["braking"]
            + w_gap * terms["gap"]
            + w_standing * terms["standing"]
            + w_collision * terms["collision"]
        )
        ep["return"] += reward
        info = {"t_s": self._t, "terms": terms}
        if ended is not None:
            ep["ended_by"] = ended
            self._end_episode(ended)
        return obs, reward, ended == "collision", ended == "duration", info

    def _command(self, action) -> None:
        """The agent's action where the chain reads it: clipped to the space, NaN refused."""
        if self._speed_action:
            v = float(action[0]) if hasattr(action, "__len__") else float(action)
            if v != v:
                raise ValueError("Ring-v0: the target speed is NaN")
            self._law_cmd[0] = min(max(v, 0.0), self._u_mps)
            return
        acc, brk = float(action[0]), float(action[1])
        if acc != acc or brk != brk:
            raise ValueError(f"Ring-v0: pedal positions ({acc}, {brk}) hold NaN")
        ext = self._chain.ext
        ext[0, 0], ext[0, 1] = min(max(acc, 0.0), 1.0), min(max(brk, 0.0), 1.0)

    def _advance(self) -> tuple[np.ndarray, dict[str, float], str | None]:
        """The held action's SUMO steps: the session engine's step, SUMO's, the next
        row sensed; the observation after them, the reward terms integrated over the
        steps, and how the episode ended (``collision``, ``duration`` or None)."""
        road, out, advance = self._road, self._out, self._road.advance_observed
        brake, floor_m, still = self._brake, self.weights.gap_floor_m, self._standstill_mps
        spread = braking = short = standing = 0.0
        ended = None
        k, t, last = self._k, self._t, self._last
        for _ in range(self.decision_steps):
            # row k was sensed (no contact: the episode would have ended): the chain
            # drives it, SUMO steps, row k + 1 is sensed
            t = advance(k, t, still, out)
            k += 1
            self._k, self._t = k, t
            gap, v, v_lead, sd, n_still = out.tolist()
            spread += sd
            standing += n_still
            braking += brake[0]
            if gap < floor_m:
                short += floor_m - gap
            if gap <= 0.0:
                ended = "collision"
                break
            if k >= last:
                ended = "duration"
                break
        dt = self._dt_s
        terms = {
            "speed_spread": float(spread) * dt,
            "braking": float(braking) * dt,
            "gap": float(short) * dt,
            "standing": float(standing) * dt / road.n_veh,
            "collision": 1.0 if ended == "collision" else 0.0,
        }
        return np.array([gap, v, v_lead, self._u_mps]), terms, ended

    def _end_episode(self, ended_by: str) -> None:
        """Write the episode's recording if asked (once per episode)."""
        ep = self._episode
        if ep is None or ep.get("written") or self.record_dir is None or self._road is None:
            return
        ep["written"] = True
        ep["ended_by"] = ep["ended_by"] or ended_by
        self.record_dir.mkdir(parents=True, exist_ok=True)
        n = 0
        while (self.record_dir / f"episode-{n:04d}").exists():
            n += 1
        out = self.record_dir / f"episode-{n:04d}"
        out.mkdir()
        rows = self._k + 1
        self._road.write_trajectories(out / "trajectories", "parquet", rows, 0)
        write_table(self._road.ego_table(rows), out / "ego", "parquet")
        summary = {
            "traffic_seed": ep["traffic_seed"],
            "action": self.action,
            "decision_steps": self.decision_steps,
            "steps": self._k,
            "end_time_s": self._t,
            "ended_by": ep["ended_by"],
            "return": ep["return"],
            "weights": self.weights.as_dict(),
        }
        (out / "episode.json").write_text(json.dumps(summary, indent=1) + "\n")

    def close(self) -> None:
        """End the simulation (a new environment may then start in this process) and
        remove the episode's SUMO files; an unfinished episode's recording is written."""
        self._end_episode("closed")
        self._episode = None
        self._road = self._ring = None  # the network was in the removed files
        self._held.release()
        super().close()
