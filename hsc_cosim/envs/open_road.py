"""Every equipped car of an open road acting through one shared policy.

:class:`OpenRoadCars` is a vector interface, not a ``gymnasium.Env``: on an open road
cars enter and leave, so the number of agents changes every step, which Gymnasium's
fixed spaces cannot say. Each step takes one action row per equipped car that the last
observation listed and returns one observation row per equipped car now on the road
(``info["ids"]`` names them), as a controller plug-in receives its readings: NumPy
arrays over every car at once, so 500 cars cost one policy call. The session is the
open-road session's (:func:`hsc_cosim.session.open_road.start_sumo`,
:class:`hsc_cosim.session.open_road.OpenRoad`, the engine's
:class:`hsc_cosim.session.engine.Stepper`), without its outputs.
"""

from __future__ import annotations

import tempfile
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hsc_cosim.envs.reward import RewardWeights
from hsc_cosim.envs.ring import AGENT_LAW, OneSimulationPerProcess, _Held, check_action
from hsc_cosim.models.chain import Chain
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.kinds import KINDS
from hsc_cosim.scenario.load import load_scenario, settings_overrides
from hsc_cosim.scenario.open_road import OpenRoadScenario
from hsc_cosim.scenario.schema import MAX_SEED, MetricsConfig, ScenarioError
from hsc_cosim.session.engine import Fleet, LoopState, Stepper
from hsc_cosim.session.open_road import OpenRoad, start_sumo
from hsc_cosim.sumo.bridge import SumoBridge

STANDSTILL_MPS = MetricsConfig().standstill_speed_mps
"""Below this speed a car stands (the ring's ``metrics.standstill_speed_mps``)."""


class AgentRoad(OpenRoad):
    """The open road with its equipped cars seated for an agent: the automation with the
    agent as its law (``speed``) or the agent's pedals (``pedals``); a row is sensed once
    (the observation's, then the step's)."""

    def __init__(self, action: str, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kind = "automated" if action == "speed" else "external"
        self.condition = CONDITIONS["automated"] if action == "speed" else CONDITIONS["idm"]

    def sense(self, k: int, t: float, fleet: Fleet):
        if k == self.sensed_k:  # read for the observation; SUMO has not stepped since
            return fleet.ids, fleet.gap_m[: len(fleet.ids)]
        return super().sense(k, t, fleet)

    def _seat(self, fleet: Fleet, vid: str, v0: float, mean_mps: float | None = None) -> None:
        """Seat the car; until its first action it holds its speed (``speed``) or coasts
        with both pedals up (``pedals``)."""
        super()._seat(fleet, vid, v0, mean_mps)
        slot = fleet.slot_of.get(vid)
        if slot is not None:
            fleet.chain.ext[slot] = 0.0


class OpenRoadCars:
    """The equipped cars of an open road (``kind: highway`` or ``sumocfg``) as agents of
    one shared policy.

    Parameters
    ----------
    scenario : path
        An open-road scenario file (``scenarios/highway.yaml``) or a ``.sumocfg``.
    settings : mapping, optional
        Scenario keys as ``--set`` takes them.
    action, decision_steps, w_*, gap_floor_m
        As :class:`hsc_cosim.envs.ring.RingEnv`'s; the target speed of a car is clipped
        to ``[0, vehicle.max_speed_mps]``.

    ``reset(seed=s)`` returns ``(obs, info)``: ``obs`` one row per equipped car
    ``[gap_m, speed_mps, leader_speed_mps, speed_limit_mps]`` (its sensor's readings;
    no leader within the sensor's range reads that range and the car's limit),
    ``info["ids"]`` their SUMO ids. ``step(actions)`` takes one row per car of the last
    observation (``(n,)`` speeds or ``(n, 2)`` pedals) and returns ``obs, rewards,
    done, truncated, info``: ``rewards`` and ``done`` one entry per car that acted (in
    the order of the actions; ``done``: it left the road), ``truncated`` True at the
    session's end, ``info["ids"]`` the rows of ``obs`` (cars that entered are new rows,
    cars that left are gone), ``info["actors"]`` the rows of ``rewards``. Per car, the
    reward's ``speed_spread`` is its speed difference to its leader, ``standing``
    whether it stands, ``collision`` its first contact.
    """

    def __init__(
        self,
        scenario: str | Path,
        settings: Mapping[str, object] | None = None,
        *,
        action: str = "speed",
        decision_steps: int = 1,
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
        extra: dict[str, object] = {"failure.enabled": False, "condition": "automated"}
        if action == "speed":
            extra |= {
                "controller.kind": "plugin",
                "controller.target": AGENT_LAW,
                "controller.params": {},
            }
        scn = load_scenario(scenario, *settings_overrides({**(settings or {}), **extra}))
        if not KINDS[scn.kind].open_road:
            raise ScenarioError(f"{scenario}: OpenRoadCars takes an open road, not kind {scn.kind}")
        if scn.sensor.noisy:
            raise ScenarioError("sensor: OpenRoadCars observes the ideal sensor (no noise)")
        self.scenario: OpenRoadScenario = scn
        self.action, self.decision_steps = action, decision_steps
        self._held = _Held()
        self._finalizer = weakref.finalize(self, _Held.release, self._held)
        self._rng = np.random.default_rng()
        self._ended = True

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start the session of traffic seed ``seed`` (default: drawn from the generator
        the last seed started)."""
        if seed is not None:
            if not 0 <= seed <= MAX_SEED:
                raise ValueError(f"seed: a traffic seed from 0 to {MAX_SEED}, not {seed}")
            self._rng = np.random.default_rng(seed)
            traffic_seed = int(seed)
        else:
            traffic_seed = int(self._rng.integers(0, MAX_SEED, endpoint=True))
        held = self._held
        held.release()  # the last session's SUMO and files
        if SumoBridge.simulation_loaded():
            raise OneSimulationPerProcess(
                "OpenRoadCars: this process already runs a SUMO simulation (libsumo runs one "
                "per process): close it, or run this in a process of its own"
            )
        held.tmp = Path(tempfile.mkdtemp(prefix="hsc-cosim-env-"))
        (held.tmp / "sumo").mkdir()
        scn = self.scenario.model_copy(update={"seed": traffic_seed})
        info: dict[str, Any] = {}
        held.bridge, net, route = start_sumo(scn, held.tmp, held.tmp / "sumo", None, False, info)
        self._road = AgentRoad(self.action, scn, net, route, held.bridge, info)
        chain = Chain(scn, scn.max_equipped)
        chain.law = None  # the agent is the law: step() writes its commands
        own = KINDS[scn.kind].own_network
        self._fleet = Fleet(chain, sync_speed=True, track_limits=own)
        self._chain = chain
        self._road.traffic(self._fleet, *held.bridge.step())
        self._stepper = Stepper(held.bridge, self._road, self._fleet, LoopState())
        self._last = scn.n_steps - 1
        self._k, self._t = 0, held.bridge.time_s()
        self._road.sense(0, self._t, self._fleet)
        self._touching: set[str] = set()
        self._ended = False
        return self._observe(), {"ids": list(self._fleet.ids), "t_s": self._t}

    def _observe(self) -> np.ndarray:
        f, n = self._fleet, len(self._fleet.ids)
        return np.column_stack(
            [f.gap_m[:n], f.speed_mps[:n], f.leader_speed_mps[:n], f.limit_mps[:n]]
        )

    def _command(self, actions, n: int) -> None:
        a = np.asarray(actions, dtype=float)
        shape = (n,) if self.action == "speed" else (n, 2)
        if a.shape != shape:
            raise ValueError(
                f"OpenRoadCars: actions of shape {a.shape}, not {shape} (one row a car)"
            )
        if np.isnan(a).any():
            raise ValueError("OpenRoadCars: the actions hold NaN")
        slots = self._fleet._slots
        if self.action == "speed":
            top = self.scenario.vehicle.max_speed_mps
            self._chain.slots["law_cmd_mps"][slots] = np.clip(a, 0.0, top)
        else:
            self._chain.ext[slots] = np.clip(a, 0.0, 1.0)

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, dict[str, Any]]:
        """Hold the cars' actions for ``decision_steps`` SUMO steps; see the class."""
        if self._ended:
            raise RuntimeError("OpenRoadCars: call reset() before step() (and after its end)")
        fleet, bridge, road = self._fleet, self._held.bridge, self._road
        actors = list(fleet.ids)
        n = len(actors)
        self._command(actions, n)
        terms = {name: np.zeros(n) for name in ("speed_spread", "braking", "gap", "standing")}
        collision = np.zeros(n)
        left = np.zeros(n, dtype=bool)
        floor_m, still = self.weights.gap_floor_m, STANDSTILL_MPS
        for _ in range(self.decision_steps):
            self._stepper.advance(self._k, self._t)
            road.traffic(fleet, *bridge.step())
            self._k += 1
            self._t = bridge.time_s()
            road.sense(self._k, self._t, fleet)
            row = {v: i for i, v in enumerate(fleet.ids)}
            at = np.array([row.get(v, -1) for v in actors], dtype=np.int64)
            left |= at < 0
            here = np.flatnonzero(at >= 0)
            i = at[here]
            gap, v = fleet.gap_m[i], fleet.speed_mps[i]
            terms["speed_spread"][here] += np.abs(v - fleet.leader_speed_mps[i])
            terms["braking"][here] += self._chain.slots["brake"][fleet._slots[i]]
            terms["gap"][here] += np.maximum(floor_m - gap, 0.0)
            terms["standing"][here] += v < still
            touching = {actors[j] for j in here[gap <= 0.0]}
            for j in here[gap <= 0.0]:
                if actors[j] not in self._touching:
                    collision[j] = 1.0
            self._touching = touching | (self._touching - {actors[j] for j in here})
            if self._k >= self._last:
                self._ended = True
                break
        w, dt = self.weights, self.scenario.step_length_s
        rewards = -(
            dt
            * (
                w.speed_spread * terms["speed_spread"]
                + w.braking * terms["braking"]
                + w.gap * terms["gap"]
                + w.standing * terms["standing"]
            )
            + w.collision * collision
        )
        info = {
            "ids": list(fleet.ids),
            "actors": actors,
            "t_s": self._t,
            "terms": {k: v * dt for k, v in terms.items()} | {"collision": collision},
        }
        return self._observe(), rewards, left, self._ended, info

    def close(self) -> None:
        """End the simulation and remove the session's SUMO files."""
        self._ended = True
        self._held.release()
