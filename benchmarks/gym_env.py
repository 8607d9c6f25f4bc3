"""``hsc_cosim/Ring-v0`` against SUMO alone, and two workers against one, side by side.

Part 1, one SUMO step per action, every measurement in this process on the same ring
files, alternating, best of ``--repeat``:

* SUMO alone: libsumo's ``simulationStep`` in a loop, nothing else (no outputs, no
  getters): what SUMO itself costs a step;
* the floor: a bare libsumo loop that does what the environment must (every car's
  speed and the odometers of the ego and its leader read, the ring's compiled step, the
  ego's ``setSpeed``), as a ``gymnasium.Env`` behind the wrappers ``gymnasium.make``
  adds;
* ``Ring-v0`` itself, unwrapped and through ``gymnasium.make``.

Part 2, throughput in SUMO steps per second against the decision interval (1, 5, 10, 50
SUMO steps an action; 100 and 200 beside): one environment in this process, and
``gymnasium.vector.AsyncVectorEnv`` with two spawned workers (each its own libsumo), on
the wall clock and on the CPU time of the busiest process (what two free cores would
give). First, the machine's ceiling: SUMO alone, and ``Ring-v0`` without the vector and
its pipes, in two processes at once against one (on a shared machine another's work takes
the second core).

The policy is a constant target speed of 3 m/s (no contact in an episode). The targets
(issue 33): ``Ring-v0`` at least 0.7x SUMO alone's steps per second; two workers at
least 1.6x one at an interval chosen.

Run: ``.venv/bin/python benchmarks/gym_env.py [--repeat 3] [--steps 4000]
[--vector-steps 20000]`` (about four minutes).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import libsumo
import numpy as np

import hsc_cosim.envs  # noqa: F401 (registers Ring-v0)
from hsc_cosim.envs.ring import RingEnv, ring_scenario
from hsc_cosim.session.ring import ring_bridge, ring_files

ACTION = np.array([3.0])
INTERVALS = (1, 5, 10, 50, 100, 200)


class Floor(gym.Env):
    """The least an environment of the ring can do a step, on libsumo directly: the
    environment's own ring, chain and compiled kernels, driven by a bare loop (every
    car's speed and the odometers of the ego and its leader read, the ring's compiled
    step, the ego's ``setSpeed``, SUMO's step and time, the observation's kernel)."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-1e3, 1e3, shape=(4,), dtype=np.float64)
        self.action_space = gym.spaces.Box(0.0, 7.0, shape=(1,), dtype=np.float64)
        self.env: RingEnv | None = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.env is not None:
            self.env.close()
        self.env = RingEnv()
        self.env.reset(seed=seed)
        road = self.env._road
        self.road, self.ids, self.ego = road, road.ids, road.ids[0]
        self.step_args, self.sensor = road._step_args, road._sensor
        self.slot, self.law_cmd = self.env._chain.slots[0], self.env._law_cmd
        self.out, self.k, self.j = np.zeros(5), 0, road.j
        return np.zeros(4), {}

    def step(self, action):
        lib = libsumo.libsumo._libsumo
        road, k, j, ids = self.road, self.k, self.j, self.ids
        t = lib.simulation_getTime()
        self.law_cmd[0] = action[0]
        self.road.speed_m[k] = [*map(lib.vehicle_getSpeed, ids)]
        d = road.dist_m[k]
        d[0], d[j] = lib.vehicle_getDistance(ids[0]), lib.vehicle_getDistance(ids[j])
        road._ring_step(k, t, False, *self.step_args)
        lib.vehicle_setSpeed(self.ego, float(self.slot["speed_mps"]))
        lib.simulation_step(0.0)
        k = self.k = k + 1
        o = self.out
        self.j = road._observe_ring(k, lib.simulation_getTime(), *self.sensor, 0.1, o)
        return np.array([o[0], o[1], o[2], 7.0]), 0.0, False, False, {}

    def close(self):
        if self.env is not None:
            self.env.close()


def rate(step, n: int) -> float:
    """Steps per second of this process's CPU time (other work on the machine aside)."""
    t0 = time.process_time()
    for _ in range(n):
        step(ACTION)
    return n / (time.process_time() - t0)


def sumo_alone(sumo_dir: Path, n: int) -> float:
    scn = ring_scenario(None, {"seed": 1})
    ring, _ = ring_files(scn, sumo_dir, False)
    bridge = ring_bridge(scn, ring, sumo_dir, False)
    step = libsumo.simulationStep
    t0 = time.process_time()
    for _ in range(n):
        step()
    elapsed = time.process_time() - t0
    bridge.close()
    return n / elapsed


def part1(repeat: int, n: int, tmp: Path) -> None:
    gym.register("hsc_cosim_bench/Floor-v0", entry_point=Floor)
    best: dict[str, float] = {}

    def note(name: str, value: float) -> None:
        best[name] = max(best.get(name, 0.0), value)

    for _ in range(repeat):
        note("SUMO alone", sumo_alone(tmp, n))
        floor = gym.make("hsc_cosim_bench/Floor-v0")
        floor.reset(seed=1)
        note("floor (wrapped)", rate(floor.step, n))
        floor.close()
        env = RingEnv()
        env.reset(seed=1)
        note("Ring-v0 (unwrapped)", rate(env.step, n))
        env.close()
        env = gym.make("hsc_cosim/Ring-v0")
        env.reset(seed=1)
        note("Ring-v0 (gymnasium.make)", rate(env.step, n))
        env.close()
    alone = best["SUMO alone"]
    print(
        f"one SUMO step per action, {n} steps, best of {repeat} alternating runs "
        f"(CPU time of this process; load average {os.getloadavg()[0]:.1f})"
    )
    print(f"{'':28s} {'steps/s':>9s} {'x SUMO alone':>13s}")
    for name, value in best.items():
        print(f"{name:28s} {value:9.0f} {value / alone:13.2f}")


def cpu_s(pid: int) -> float:
    """User and system CPU seconds of process ``pid`` so far (Linux's /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def vector_rate(envs, interval: int, n_sumo: int, pids: list[int]) -> tuple[float, float]:
    """SUMO steps per second of ``envs`` on the wall clock, and on the CPU time of the
    busiest of the processes ``pids`` (no episode ends within ``n_sumo`` steps)."""
    n_envs = max(len(pids), 1)
    envs.reset(seed=1)
    actions = np.tile(ACTION, (n_envs, 1)) if pids else ACTION
    decisions = n_sumo // interval
    before = [cpu_s(p) for p in pids] or [time.process_time()]
    t0 = time.perf_counter()
    for _ in range(decisions):
        envs.step(actions)
    wall = time.perf_counter() - t0
    after = [cpu_s(p) for p in pids] or [time.process_time()]
    busiest = max(b - a for a, b in zip(before, after, strict=True))
    steps = decisions * interval * n_envs
    return steps / wall, steps / max(busiest, 1e-9)


def _alone_in_a_process(n: int, env: bool, barrier, results) -> None:
    """``n`` bare SUMO steps in this (spawned) process, or ``n`` SUMO steps of ``Ring-v0``
    at a decision interval of 50 (``env``), started with the others (``barrier``); puts
    the wall-clock start and end (the system's monotonic clock)."""
    with tempfile.TemporaryDirectory() as tmp:
        if env:
            ring = gym.make("hsc_cosim/Ring-v0", decision_steps=50, duration_s=n * 0.1 + 10.0)
            ring.reset(seed=1)
            step, count, close = (lambda: ring.step(ACTION)), n // 50, ring.close
        else:
            scn = ring_scenario(None, {"seed": 1})
            files, _ = ring_files(scn, Path(tmp), False)
            step, count = libsumo.simulationStep, n
            close = ring_bridge(scn, files, Path(tmp), False).close
        barrier.wait()
        t0 = time.perf_counter()
        for _ in range(count):
            step()
        results.put((t0, time.perf_counter()))
        close()


def ceiling(repeat: int, n: int, env: bool = False) -> float:
    """How many times one process's SUMO steps two processes make on this machine now:
    SUMO alone (or ``Ring-v0`` at an interval of 50, ``env``) in one spawned process,
    then in two started together, on the wall clock from the first start to the last
    end (the best of ``repeat``)."""
    ctx = multiprocessing.get_context("spawn")
    best = 0.0
    for _ in range(repeat):
        spans = []
        for n_procs in (1, 2):
            barrier, results = ctx.Barrier(n_procs), ctx.Queue()
            procs = [
                ctx.Process(target=_alone_in_a_process, args=(n, env, barrier, results))
                for _ in range(n_procs)
            ]
            for p in procs:
                p.start()
            times = [results.get() for _ in procs]
            for p in procs:
                p.join()
            spans.append(max(t[1] for t in times) - min(t[0] for t in times))
        best = max(best, 2.0 * spans[0] / spans[1])
    return best


def part2(repeat: int, n: int) -> None:
    print(
        f"\nSUMO alone in two processes at once: x{ceiling(repeat, 5 * n):.2f} one process's "
        "steps (the machine's parallel ceiling now); Ring-v0 at an interval of 50 in two "
        f"processes at once (no vector, no pipes): x{ceiling(repeat, n, env=True):.2f}"
    )
    print(
        f"\nthroughput [SUMO steps/s] against the decision interval, {n} SUMO steps an "
        f"env (load average {os.getloadavg()[0]:.1f}); wall clock, and on CPU time (the "
        "busiest process's: what free cores would give)"
    )
    print(
        f"{'interval':>8s} {'one env':>9s} {'2 workers':>10s} {'ratio':>6s}  "
        f"{'one env CPU':>11s} {'2 workers CPU':>13s} {'ratio':>6s}"
    )
    for interval in INTERVALS:
        best = np.zeros(4)
        for _ in range(repeat):
            long = {"decision_steps": interval, "duration_s": n * 0.1 + 10.0}  # no episode end
            env = gym.make("hsc_cosim/Ring-v0", **long)
            one, one_cpu = vector_rate(env, interval, n, [])
            env.close()
            vec = gym.make_vec(
                "hsc_cosim/Ring-v0",
                num_envs=2,
                vectorization_mode="async",
                vector_kwargs={"context": "spawn"},
                **long,
            )
            pids = [p.pid for p in vec.processes]
            two, two_cpu = vector_rate(vec, interval, n, pids)
            vec.close()
            best = np.maximum(best, [one, two, one_cpu, two_cpu])
        one, two, one_cpu, two_cpu = best
        print(
            f"{interval:8d} {one:9.0f} {two:10.0f} {two / one:6.2f}  "
            f"{one_cpu:11.0f} {two_cpu:13.0f} {two_cpu / one_cpu:6.2f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--steps", type=int, default=4000, help="SUMO steps a measurement")
    ap.add_argument("--vector-steps", type=int, default=20000, help="SUMO steps an env, part 2")
    ap.add_argument("--skip-vector", action="store_true", help="part 1 only")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        part1(a.repeat, a.steps, Path(tmp))
    if not a.skip_vector:
        part2(a.repeat, a.vector_steps)


if __name__ == "__main__":
    main()
