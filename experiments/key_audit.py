"""Key audit: which scenario keys have no effect on a session's results?

``traffic.sigma`` was written into SUMO's IDM vType, which ignores it: a key that
did nothing. This script looks for more such keys, by measurement:

1. every leaf key of the ring :class:`hsc_cosim.scenario.schema.RingScenario` (dotted paths,
   ``controller.dx0_m[1]`` for a tuple element), with its value in scenarios/ring.yaml;
2. a perturbed valid value for each: a number moved by 20 % (10, 25 or 30 % if that is
   out of bounds or refused by a validator; a 0 moved to a small absolute value), an
   integer changed by 20 % or 1, a boolean flipped, a Literal set to another allowed
   value; a key without a valid perturbation is skipped, saying why (a perturbation
   whose session fails, e.g. SUMO cannot insert the cars, is replaced by the next one);
3. a short session per perturbation (``run_session`` in a fresh process per session,
   two at a time): participant 1, 60 s, the silent failure at 40 s, in the condition
   where the key should act (``haptic`` for the controller, pedals, driver, failure,
   vehicle and population; ``automated`` for the automation's pedal servo and the
   supervisor's takeover; ``idm`` for the traffic);
4. its ``trajectories.parquet``, ``ego.parquet`` (pandas ``equals``) and
   ``metrics.json`` (``==``, without its ``warnings`` text, which only repeats
   settings) against the baseline of the same condition; a key that changes none of
   them is run again in the other three conditions (and, in its own condition,
   perturbed the other way);
5. a key that changes nothing anywhere is classified: a label or file-layout key (not
   meant to change results), a key that acts only in a situation the short run does not
   reach (it is then re-run, with the same perturbation, in a session that reaches that
   situation, against that session's own baseline: another controller kind, the safety
   layer on, a collision, participants whose draw a population bound changes, a metric
   threshold placed where the data are, ...), or a key that does nothing (a bug like
   sigma). ``traffic.eidm_params`` is audited attribute by attribute (SUMO's EIDM).

Then the same, more coarsely, for the highway's ``traffic.*`` keys (passed to SUMO):
``hsc-cosim run scenarios/highway.yaml --duration 200 --set KEY=VALUE``, comparing
trajectories (the ring-layout keys also on scenarios/phantom_highway.yaml).

Run from the repository root::

    .venv/bin/python experiments/key_audit.py    # about 12 min on two idle cores

Everything is written under ``--out`` (default /tmp/keyaudit): the run directories,
``key_audit.json`` (every comparison) and ``key_audit.md`` (the table, also printed).
The script changes no file of the project.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import copy
import hashlib
import json
import math
import multiprocessing as mp
import os
import re
import shutil
import subprocess
import sys
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pydantic import BaseModel  # noqa: E402

from hsc_cosim.scenario.load import load_scenario, validate_scenario  # noqa: E402
from hsc_cosim.scenario.open_road import HighwayScenario  # noqa: E402
from hsc_cosim.scenario.schema import EIDM_ATTRIBUTES, RingScenario, ScenarioError  # noqa: E402

RING_YAML = ROOT / "scenarios" / "ring.yaml"
HIGHWAY_YAML = ROOT / "scenarios" / "highway.yaml"
PHANTOM_YAML = ROOT / "scenarios" / "phantom_highway.yaml"
CLI = ROOT / ".venv" / "bin" / "hsc-cosim"
CONDITIONS = ("haptic", "automated", "idm", "manual")
SHORT = {"duration_s": 60.0, "failure.time_s": 40.0, "participant": 1}
"""The short session of every comparison (over scenarios/ring.yaml)."""
FACTORS = (1.2, 0.8, 1.1, 0.9, 1.25, 0.75, 1.3, 0.7)
ZERO_STEPS = (0.1, 0.2, 0.5, 1.0)
HIGHWAY_DURATION_S = 200.0
WORKERS = 2


# --------------------------------------------------------------------------- keys


@dataclass
class Leaf:
    """One leaf key of the ring model: its dotted path, type and value in ring.yaml."""

    key: str
    annotation: object
    value: object
    primary: str = "haptic"
    perturbations: list = field(default_factory=list)  # values, best first
    skip: str | None = None


def leaves(model: type[BaseModel], value: BaseModel, prefix: str = "") -> list[Leaf]:
    """Every leaf of ``value`` (an instance of ``model``), tuple elements one by one."""
    out = []
    for name, info in model.model_fields.items():
        key = prefix + name
        v = getattr(value, name)
        if isinstance(v, BaseModel):
            out += leaves(type(v), v, key + ".")
        elif isinstance(v, tuple):
            elem = typing.get_args(info.annotation)[0]
            out += [Leaf(f"{key}[{i}]", elem, x) for i, x in enumerate(v)]
        else:
            out.append(Leaf(key, info.annotation, v))
    return out


_INDEX = re.compile(r"^(.*)\[(\d+)\]$")


def get_key(data: dict, key: str) -> object:
    node: object = data
    for part in key.split("."):
        m = _INDEX.match(part)
        node = node[m.group(1)][int(m.group(2))] if m else node[part]  # type: ignore[index]
    return node


def set_key(data: dict, key: str, value: object) -> dict:
    """A deep copy of the scenario mapping ``data`` with ``key`` set to ``value``."""
    data = copy.deepcopy(data)
    *parents, leaf = key.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
    m = _INDEX.match(leaf)
    if m:
        seq = list(node[m.group(1)])
        seq[int(m.group(2))] = value
        node[m.group(1)] = seq
    else:
        node[leaf] = value
    return data


def with_keys(data: dict, keys: dict) -> dict:
    for k, v in keys.items():
        data = set_key(data, k, v)
    return data


def valid(data: dict) -> bool:
    try:
        validate_scenario(data, "audit")
    except ScenarioError:
        return False
    return True


def why_invalid(data: dict) -> str:
    try:
        validate_scenario(data, "audit")
    except ScenarioError as err:
        return str(err).removeprefix("audit: ")
    return ""


def _sig(x: float) -> float:
    return float(f"{x:.6g}")


def candidates(leaf: Leaf, current: object) -> tuple[list, str | None]:
    """Perturbed values of ``leaf`` around ``current``, best first, or a reason for none."""
    ann, v = leaf.annotation, current
    if typing.get_origin(ann) is typing.Literal:
        others = [a for a in typing.get_args(ann) if a != v]
        return others, None if others else "a Literal with a single allowed value"
    if isinstance(v, bool):
        return [not v], None
    if isinstance(v, str):
        return [v + "-audit"], None
    if isinstance(v, dict):
        return [], "an empty mapping: any entry needs car_follow_model EIDM (validator)"
    if isinstance(v, int):
        out = []
        for f in FACTORS:
            n = round(v * f)
            if n == v:
                n = v + 1 if f > 1 else v - 1
            if n not in out:
                out.append(n)
        return out, None
    if isinstance(v, float):
        if v == 0.0:
            return [*ZERO_STEPS, *(-z for z in ZERO_STEPS)], None
        return [_sig(v * f) for f in FACTORS], None
    return [], f"type {type(v).__name__} not perturbed"


def perturb(base: dict, leaf: Leaf) -> tuple[list, str | None]:
    """Valid perturbations of ``leaf`` in the scenario mapping ``base`` (best first)."""
    current = get_key(base, leaf.key)
    values, reason = candidates(leaf, current)
    ok, refused = [], []
    for x in values:
        d = set_key(base, leaf.key, x)
        if valid(d):
            ok.append(x)
        else:
            refused.append(f"{x!r}: {why_invalid(d)}")
    if not ok:
        return [], reason or ("every candidate refused (" + "; ".join(refused[:2]) + ")")
    return ok, None


def opposite(values: list, current: object) -> object | None:
    """A second valid perturbation on the other side of ``current``, if any."""
    if not values or isinstance(current, bool) or not isinstance(current, int | float):
        return values[1] if len(values) > 1 and not isinstance(current, bool) else None
    first = values[0]
    for x in values[1:]:
        if (x - current) * (first - current) < 0:
            return x
    return None


def primary_condition(key: str) -> str:
    """The condition in which ``key`` should act."""
    if key.startswith("traffic."):
        return "idm"
    if key.startswith(("controller.pedal_servo_tau_s", "population.takeover_time_s")):
        return "automated"
    return "haptic"


# --------------------------------------------------------------------------- runs


def _run_one(spec: dict) -> dict:
    """Worker: one session in this (fresh) process; returns where and how it ended."""
    os.environ.setdefault("HSC_COSIM_CACHE", str(Path(spec["out"]).parents[1] / "net-cache"))
    out = Path(spec["out"])
    t0 = time.perf_counter()
    if out.exists():
        shutil.rmtree(out)
    if spec["kind"] == "cli":
        r = subprocess.run(
            spec["argv"] + ["--out", str(out), "--force"], cwd=ROOT, capture_output=True, text=True
        )
        err = None if r.returncode == 0 else (r.stderr.strip().splitlines() or ["?"])[-1]
        return {"out": str(out), "error": err, "wall_s": time.perf_counter() - t0}
    from hsc_cosim.session.ring import run_session

    scn = validate_scenario(spec["data"], "audit")
    err = None
    try:
        run_session(scn, spec["condition"], out, force=True)
    except Exception as e:  # a session that ends by an error still wrote what it recorded
        err = f"{type(e).__name__}: {e}"
    return {"out": str(out), "error": err, "wall_s": time.perf_counter() - t0}


class Runner:
    """Runs session specs two at a time, each in a fresh process; caches by content."""

    def __init__(self, out: Path, workers: int) -> None:
        self.runs = out / "runs"
        self.runs.mkdir(parents=True, exist_ok=True)
        self.pool = cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn"), max_tasks_per_child=1
        )
        self.done: dict[str, dict] = {}
        self.n_sessions = 0

    def spec_id(self, spec: dict) -> str:
        body = json.dumps(
            {k: spec[k] for k in ("kind", "condition", "data", "argv") if k in spec}, sort_keys=True
        )
        return hashlib.sha256(body.encode()).hexdigest()[:16]

    def run(self, specs: list[dict]) -> list[dict]:
        """Run every spec not run before; return their results in order."""
        todo = {}
        for s in specs:
            sid = self.spec_id(s)
            s["id"] = sid
            s["out"] = str(self.runs / sid)
            if sid not in self.done and sid not in todo:
                todo[sid] = s
        futures = {self.pool.submit(_run_one, s): sid for sid, s in todo.items()}
        for fut in cf.as_completed(futures):
            self.done[futures[fut]] = fut.result()
            self.n_sessions += 1
        return [self.done[s["id"]] for s in specs]

    def close(self) -> None:
        self.pool.shutdown()


def ring_spec(data: dict, condition: str | None) -> dict:
    return {"kind": "ring", "data": data, "condition": condition}


_outputs_cache: dict[str, tuple] = {}


def outputs(result: dict, tables: tuple[str, ...]) -> tuple:
    """(trajectories, ego, metrics) of a run, None for what is missing."""
    out = result["out"]
    if out in _outputs_cache:
        return _outputs_cache[out]
    import pandas as pd

    got = []
    for name in tables:
        p = Path(out) / name
        if not p.exists():
            got.append(None)
        elif name.endswith(".parquet"):
            got.append(pd.read_parquet(p))
        else:
            got.append(json.loads(p.read_text()))
    _outputs_cache[out] = tuple(got)
    return _outputs_cache[out]


RING_TABLES = ("trajectories.parquet", "ego.parquet", "metrics.json")
SHORT_NAMES = {
    "trajectories.parquet": "traj",
    "ego.parquet": "ego",
    "metrics.json": "metrics",
    "trajectories": "traj",
}


def differs(base: dict, run: dict, tables: tuple[str, ...] = RING_TABLES) -> list[str]:
    """The tables of ``run`` that differ from ``base`` (pandas ``equals``; ``==`` on the
    metrics without their ``warnings`` text)."""
    a, b = outputs(base, tables), outputs(run, tables)
    changed = []
    for name, x, y in zip(tables, a, b, strict=True):
        if x is None or y is None:
            same = x is None and y is None
        elif hasattr(x, "equals"):
            same = x.equals(y)
        else:  # the metrics; their warnings only repeat settings (e.g. the transient)
            same = {k: v for k, v in x.items() if k != "warnings"} == {
                k: v for k, v in y.items() if k != "warnings"
            }
        if not same:
            changed.append(SHORT_NAMES[name])
    return changed


# --------------------------------------------------------------------------- situations


LABELS = {
    "name": "label: the run's name and default directory, not a model input",
    "output.chunk_steps": "file layout: Parquet row-group size; the tables' content is the same",
}
"""Keys not meant to change a session's results."""

METRIC_THRESHOLDS = (
    "metrics.standstill_speed_mps",
    "metrics.brake_threshold_frac",
)
"""Metric definitions that act only where a measured value lies between two thresholds."""

LONG = {"duration_s": 160.0, "failure.time_s": 150.0}
"""A session with an analysis window (after the 75 s transient, before the failure)."""


@dataclass
class Situation:
    """A session that reaches where a key acts: ``keys`` set on the short session.

    ``value``: the perturbed value there (default: the generic perturbation of the
    situation's own value). ``kind``: ``participant`` (search for participants whose
    draw the key changes) or ``sweep`` (a metric threshold placed where the data are).
    """

    why: str
    condition: str | None
    keys: dict = field(default_factory=dict)
    value: object = None
    kind: str = "run"


def _fixed(x: float) -> dict:
    return {"kind": "lognormal", "center": x, "spread": 0.0, "lo": x, "hi": x}


def situations(key: str, base: dict, ctx: dict) -> list[Situation]:
    """The sessions in which ``key`` should act, if the short runs do not reach it."""
    k = key
    if k == "condition":
        return [
            Situation(
                "only the default condition: acts when run_session (or the CLI) "
                "is given no condition",
                None,
            )
        ]
    if k == "collision_action":
        return [
            Situation(
                "only after the ego's first contact: automated, the supervisor "
                "taking over 5 s after the hazard (the ego hits its leader)",
                "automated",
                {"population.takeover_time_s": _fixed(5.0)},
            )
        ]
    if k == "traffic.uniform_perturbation_m":
        return [
            Situation(
                "only with traffic.placement uniform", "idm", {"traffic.placement": "uniform"}
            )
        ]
    if k == "traffic.emergency_decel_mps2":
        hard, cond = ctx["hardest_traffic_braking"]
        x = max(round(0.6 * hard, 1), 0.1)
        return [
            Situation(
                f"only when a SUMO car brakes harder than it: the hardest traffic "
                f"braking in the short runs is {hard:.1f} m/s² ({cond}), so "
                f"emergency_decel_mps2 {x:g} there",
                cond,
                {"traffic.emergency_decel_mps2": x},
            )
        ]
    if k in ("controller.window_s", "controller.u_margin_mps"):
        return [
            Situation(
                "only with controller.kind adaptive_follower_stopper (window_s also pi_saturation)",
                "haptic",
                {"controller.kind": "adaptive_follower_stopper"},
            )
        ]
    if k in ("controller.pi_gamma_m", "controller.pi_safe_gap_m"):
        return [
            Situation(
                "only with controller.kind pi_saturation and the ego within "
                "gap_s + gamma (4-6 m) of its leader: pi_catch_mps 5 closes it in",
                "haptic",
                {"controller.kind": "pi_saturation", "controller.pi_catch_mps": 5.0},
            )
        ]
    if k.startswith("controller.pi_"):
        return [
            Situation(
                "only with controller.kind pi_saturation",
                "haptic",
                {"controller.kind": "pi_saturation"},
            )
        ]
    if k == "controller.headway_s":
        return [
            Situation(
                "only with controller.kind headway_follower_stopper (headway_s "
                "> 0 is refused otherwise; 0.5 there)",
                "haptic",
                {"controller.kind": "headway_follower_stopper", "controller.headway_s": 0.5},
            )
        ]
    if k in ("controller.safety_reaction_s", "controller.safety_min_gap_m"):
        return [
            Situation(
                "only with the safety layer on (controller.safety_decel_mps2 3)",
                "haptic",
                {"controller.safety_decel_mps2": 3.0},
            )
        ]
    if k == "network.lane_width_m":
        return [
            Situation(
                "only with more than one lane (network.lanes 2)", "haptic", {"network.lanes": 2}
            )
        ]
    if k == "vehicle.max_speed_mps":
        return [
            Situation(
                "the ego's SUMO maxSpeed below the speed it drives (max_speed_mps 6 on "
                "the 7 m/s ring; the ego reaches 5.8 m/s)",
                "haptic",
                {"vehicle.max_speed_mps": 6.0},
                4.8,
            ),
            Situation(
                "the idm ego's maxSpeed (max_speed_mps 6)",
                "idm",
                {"vehicle.max_speed_mps": 6.0},
                4.8,
            ),
        ]
    if k == "vehicle.max_power_w":
        return [
            Situation(
                "only above P / max_drive_force (17.8 m/s): a 1000 m ring at 30 m/s (U 30)",
                "haptic",
                {
                    "network.radius_m": 1000.0,
                    "network.speed_limit_mps": 30.0,
                    "controller.u_mps": 30.0,
                },
            )
        ]
    if k in ("vehicle.tyre_mu", "vehicle.driven_axle_load_share"):
        return [
            Situation(
                "only when traction (mu m g share, 7946 N) is below "
                "max_drive_force_n (4500 N): tyre_mu 0.4 (3532 N)",
                "haptic",
                {"vehicle.tyre_mu": 0.4},
            )
        ]
    if k == "pedals.min_stiffness_n_per_rad":
        return [
            Situation(
                "only when K + K_h (S_p - S_t) falls below it: kh_press_n_per_rad2 "
                "400 (K - 400 x 0.3 rad < 0)",
                "haptic",
                {"pedals.kh_press_n_per_rad2": 400.0},
            )
        ]
    if k == "driver.min_desired_speed_factor":
        f = math.floor(100 * ctx["participant1"].desired_speed_factor) / 100
        return [
            Situation(
                f"only when cue learning lowers the desired speed to its floor: "
                f"the floor just below participant 1's desired speed (factor "
                f"{f:g} < {ctx['participant1'].desired_speed_factor:.3f})",
                "haptic",
                {"driver.min_desired_speed_factor": f},
            )
        ]
    if k == "metrics.sustained_window_s":
        return [
            Situation(
                "only when the analysis window is between the two lengths (it "
                "decides whether the jam lifetime is defined) or a car last stands "
                "between them: idm, 108 s (a 33 s window)",
                "idm",
                {"duration_s": 108.0},
            )
        ]
    if k == "metrics.transient_s":
        return [
            Situation(
                "only with an analysis window (the session longer than the "
                "transient): 160 s, failure at 150 s",
                "haptic",
                dict(LONG),
            )
        ]
    if k in METRIC_THRESHOLDS:
        cond = "haptic"
        return [
            Situation(
                "only where a measured value lies between the old and the new "
                "threshold; not so at the default in a 160 s session",
                cond,
                dict(LONG),
                kind="sweep",
            )
        ]
    if k == "failure.max_after_s":
        return [
            Situation(
                "only when the driver has not braked by max_after_s after the "
                "failure: max_after_s 20 (perturbed to 16) < the haptic "
                "participant's 19.3 s",
                "haptic",
                {"failure.max_after_s": 20.0},
                16.0,
            )
        ]
    if k == "failure.observe_s":
        return [
            Situation(
                "only when the driver brakes within observe_s of the failure "
                "(automated: takeover about 2 s after it)",
                "automated",
            )
        ]
    if k == "population.anticipation.kind":
        return [
            Situation(
                "lognormal needs lo > 0: anticipation.lo 0.05",
                "haptic",
                {"population.anticipation.lo": 0.05},
            )
        ]
    m = re.match(r"^population\.(\w+)\.(lo|hi)$", k)
    if m:
        cond = "automated" if m.group(1) == "takeover_time_s" else "haptic"
        return [
            Situation(
                "only for participants whose draw falls between the old and the "
                "new bound (participant 1's does not)",
                cond,
                kind="participant",
            )
        ]
    return []


def participants_whose_draw_changes(
    base: dict,
    key: str,
    value: object,
    n: int = 3,
) -> tuple[int, list[int]] | None:
    """(population seed, the first ``n`` participants) whose draw of the parameter the
    perturbation changes, searching seeds 1-50 and participants up to 10 000.

    The draws are :func:`hsc_cosim.models.driver.draw`'s stream (one generator per seed and
    parameter; the k-th accepted value), so the k-th draw changes from the first k at
    which the accepted positions of the two ranges part.
    """
    import zlib

    import numpy as np

    from hsc_cosim.models.driver import draw
    from hsc_cosim.scenario.schema import MAX_PARTICIPANTS

    param = key.split(".")[1]
    da = getattr(validate_scenario(base, "audit").population, param)
    db = getattr(validate_scenario(set_key(base, key, value), "audit").population, param)
    for seed in range(1, 51):
        rng = np.random.default_rng([seed, zlib.crc32(param.encode())])
        z = rng.standard_normal(4_000_000)
        if da.kind == "lognormal":
            x = da.center * np.exp(da.spread * z)
        else:
            x = da.center + da.spread * z
        ia = np.flatnonzero((x >= da.lo) & (x <= da.hi))[:MAX_PARTICIPANTS]
        ib = np.flatnonzero((x >= db.lo) & (x <= db.hi))[:MAX_PARTICIPANTS]
        m = min(ia.size, ib.size)
        apart = np.flatnonzero(ia[:m] != ib[:m])
        if apart.size:
            ks = [int(i) + 1 for i in apart[:n]]
            ks = [k for k in ks if draw(da, seed, param, k) != draw(db, seed, param, k)]
            if ks:
                return seed, ks
    return None


def threshold_value(run_dir: str, key: str, default: float, base: dict) -> tuple | None:
    """A value of a metric threshold at which a 20 % move changes the run's metrics
    (recomputed from its files, no new session; values default x 1.2^i, x0.23-15):
    ``(value, moved value)``, or None."""
    from hsc_cosim.metrics.ring import compute_metrics

    info = json.loads((Path(run_dir) / "run.json").read_text())
    name = key.split(".")[1]
    cache: dict[float, dict] = {}

    def metrics_at(v: float) -> dict:
        if v not in cache:
            i = copy.deepcopy(info)
            i["scenario"]["metrics"][name] = v
            m = compute_metrics(run_dir, i)
            m.pop("warnings", None)
            cache[v] = m
        return cache[v]

    for i in (*range(0, 16), *range(-1, -9, -1)):
        v, w = _sig(default * 1.2**i), _sig(default * 1.2 ** (i + 1))
        if valid(set_key(base, key, w)) and metrics_at(v) != metrics_at(w):
            return v, w
    return None


# --------------------------------------------------------------------------- audit


@dataclass
class Row:
    key: str
    default: object
    perturbation: str = ""
    tried: list = field(default_factory=list)  # "condition: changed tables / -"
    changed: bool = False
    classification: str = ""
    reason: str = ""


def fmt_value(v: object) -> str:
    if isinstance(v, dict) and v.get("spread") == 0:
        return f"fixed {v['center']:g}"
    return json.dumps(v) if not isinstance(v, float) else f"{v:g}"


def note_of(changed: list[str], *results: dict) -> str:
    note = ",".join(changed) if changed else "-"
    err = next((r["error"] for r in results if r["error"]), None)
    return note + (f" (error: {err[:70]})" if err else "")


def hardest_braking(baselines: dict) -> tuple[float, str]:
    """The hardest deceleration of any SUMO traffic car in the short baselines."""
    best = (0.0, "idm")
    for c, r in baselines.items():
        traj = outputs(r, RING_TABLES)[0]
        a = float(-traj.loc[~traj["is_ego"], "accel_mps2"].min())
        best = max(best, (a, c))
    return best


def participant_situations(base: dict, lf: Leaf, sit: Situation) -> list[Situation]:
    """Sessions of up to three participants whose draw the perturbation of a bound
    changes; where none is found, the same with the distribution's spread doubled."""
    param = lf.key.split(".")[1]
    x = lf.perturbations[0]
    for keys in (
        {},
        {f"population.{param}.spread": 2 * get_key(base, f"population.{param}.spread")},
    ):
        b = with_keys(base, keys)
        if not (valid(b) and valid(set_key(b, lf.key, x))):
            continue
        found = participants_whose_draw_changes(b, lf.key, x)
        if found:
            seed, ks = found
            wide = " (the spread doubled: the bound is far in the tail)" if keys else ""
            return [
                Situation(
                    f"{sit.why}: e.g. population seed {seed}, participant {k}{wide}",
                    sit.condition,
                    {**keys, "population.seed": seed, "participant": k},
                    x,
                )
                for k in ks
            ]
    return []


def run_situations(runner: Runner, base: dict, todo: list, rows: dict) -> dict[str, list]:
    """Run each (leaf, situation) as a pair of sessions (the situation, and it with the
    key perturbed); note them in the rows; return per key ``(changed, situation, tables)``."""
    specs, plan = [], []
    for lf, sit in todo:
        sbase = with_keys(base, sit.keys)
        x = sit.value
        if x is None:
            values, reason = perturb(sbase, lf)
            if not values:
                rows[lf.key].tried.append(
                    f"situation '{sit.why}': no valid perturbation ({reason})"
                )
                continue
            x = values[0]
        pert = set_key(sbase, lf.key, x)
        if not valid(sbase) or not valid(pert):
            bad = why_invalid(sbase) or why_invalid(pert)
            rows[lf.key].tried.append(f"situation '{sit.why}': invalid ({bad})")
            continue
        specs += [ring_spec(sbase, sit.condition), ring_spec(pert, sit.condition)]
        plan.append((lf, sit, x, get_key(sbase, lf.key)))
    results = runner.run(specs)
    out: dict[str, list] = {}
    for i, (lf, sit, x, was) in enumerate(plan):
        b, r = results[2 * i], results[2 * i + 1]
        ch = differs(b, r)
        ok = bool(ch) and not (b["error"] or r["error"])
        cond = sit.condition or "no condition given"
        extra = ", ".join(f"{k}={fmt_value(v)}" for k, v in sit.keys.items() if k != lf.key)
        where = f"{cond}{', ' + extra if extra else ''}"
        rows[lf.key].tried.append(
            f"situation {where} ({fmt_value(was)} -> {fmt_value(x)}): {note_of(ch, b, r)}"
        )
        out.setdefault(lf.key, []).append((ok, sit, ch))
    return out


def ring_audit(runner: Runner, log) -> list[Row]:
    from hsc_cosim.models.driver import participant

    scn = load_scenario(RING_YAML)
    defaults = scn.model_dump(mode="json")
    base = with_keys(defaults, SHORT)
    all_leaves = leaves(RingScenario, scn)
    rows = {lf.key: Row(lf.key, get_key(defaults, lf.key)) for lf in all_leaves}
    for lf in all_leaves:
        lf.primary = primary_condition(lf.key)
        lf.perturbations, lf.skip = perturb(base, lf)
    t0 = time.perf_counter()
    baselines = dict(
        zip(CONDITIONS, runner.run([ring_spec(base, c) for c in CONDITIONS]), strict=True)
    )
    for c, r in baselines.items():
        if r["error"]:
            raise SystemExit(f"baseline {c} failed: {r['error']}")
    ctx = {
        "hardest_traffic_braking": hardest_braking(baselines),
        "participant1": participant(validate_scenario(base, "audit").population, 1),
    }

    def compare(jobs: list[tuple[Leaf, str, object, str]]) -> list[bool]:
        """Run (leaf, condition, value, label) against the short baseline of condition;
        returns, per job, whether the session ended by an error."""
        specs = [ring_spec(set_key(base, lf.key, x), c) for lf, c, x, _ in jobs]
        errors = []
        for (lf, c, _, label), res in zip(jobs, runner.run(specs), strict=True):
            ch = differs(baselines[c], res)
            row = rows[lf.key]
            row.tried.append(f"{label}: {note_of(ch, res)}")
            row.changed = row.changed or (bool(ch) and not res["error"])
            errors.append(bool(res["error"]))
        return errors

    # stage 1: each key in its own condition (a perturbation whose session fails is
    # replaced by the next one)
    jobs, used = [], {}
    for lf in all_leaves:
        row = rows[lf.key]
        if lf.skip:
            row.classification, row.reason = "skipped", lf.skip
            continue
        used[lf.key] = 0
        jobs.append((lf, lf.primary, lf.perturbations[0], lf.primary))
    for _ in range(3):
        errors = compare(jobs)
        retry = []
        for (lf, c, x, _), err in zip(jobs, errors, strict=True):
            rows[lf.key].perturbation = f"{fmt_value(get_key(base, lf.key))} -> {fmt_value(x)}"
            if err and used[lf.key] + 1 < len(lf.perturbations):
                used[lf.key] += 1
                y = lf.perturbations[used[lf.key]]
                retry.append((lf, c, y, f"{c} at {fmt_value(y)}"))
        if not retry:
            break
        jobs = retry
    log(f"stage 1: {len(used)} keys in their own condition, {time.perf_counter() - t0:.0f} s")

    # stage 2: the other conditions, and the other direction in the key's own one
    t0 = time.perf_counter()
    jobs = []
    for lf in all_leaves:
        if lf.skip or rows[lf.key].changed:
            continue
        x = lf.perturbations[used[lf.key]]
        jobs += [(lf, c, x, c) for c in CONDITIONS if c != lf.primary]
        y = opposite(lf.perturbations, get_key(base, lf.key))
        if y is not None and y != x:
            jobs.append((lf, lf.primary, y, f"{lf.primary} at {fmt_value(y)}"))
    compare(jobs)
    log(f"stage 2: {len(jobs)} sessions for the unchanged keys, {time.perf_counter() - t0:.0f} s")

    # stage 3: the situations each unchanged key acts in. Alternatives (several
    # participants) are tried one round at a time, until one changes something.
    t0 = time.perf_counter()
    n_sessions = runner.n_sessions
    todo: dict[str, list[list[Situation]]] = {}  # key: rounds of situations
    sweeps: list[tuple[Leaf, Situation]] = []
    leaf_of = {lf.key: lf for lf in all_leaves}
    for lf in all_leaves:
        row = rows[lf.key]
        if row.changed:
            continue
        if lf.key in LABELS:
            row.classification, row.reason = "label/layout", LABELS[lf.key]
            continue
        sits = situations(lf.key, base, ctx)
        if not sits:
            if not lf.skip:
                row.classification = "does nothing"
                row.reason = "unchanged in every condition; no situation known where it acts"
            continue
        for sit in sits:
            if sit.kind == "participant":
                alts = participant_situations(base, lf, sit)
                if not alts:
                    row.classification = "does nothing"
                    row.reason = (
                        "no participant up to 10 000 of population seeds 1-50 "
                        "draws differently, even at twice the spread"
                    )
                    continue
                todo.setdefault(lf.key, []).extend([a] for a in alts)
            elif sit.kind == "sweep":
                sweeps.append((lf, sit))
            else:
                todo.setdefault(lf.key, [[]])[0].append(sit)
    if sweeps:  # place each threshold where the data of its long session are
        res = runner.run([ring_spec(with_keys(base, s.keys), s.condition) for _, s in sweeps])
        for (lf, sit), r in zip(sweeps, res, strict=True):
            found = threshold_value(r["out"], lf.key, get_key(base, lf.key), base)
            if found is None:
                rows[lf.key].classification = "does nothing"
                rows[lf.key].reason = "metrics never change by a 20 % move (swept x0.23-15)"
                continue
            v, w = found
            todo.setdefault(lf.key, [[]])[0].append(
                Situation(f"{sit.why}: at {v:g} they do", sit.condition, {**sit.keys, lf.key: v}, w)
            )
    outcomes: dict[str, list] = {}
    for r in range(max((len(v) for v in todo.values()), default=0)):
        batch = [
            (leaf_of[k], sit)
            for k, rounds in todo.items()
            if r < len(rounds) and not any(ok for ok, _, _ in outcomes.get(k, []))
            for sit in rounds[r]
        ]
        for key, result in run_situations(runner, base, batch, rows).items():
            outcomes.setdefault(key, []).extend(result)
    for key, results in outcomes.items():
        row = rows[key]
        hit = next(((s, ch) for ok, s, ch in results if ok), None)
        if hit:
            row.classification = "situational"
            row.reason = f"{hit[0].why}; re-run there: changes {','.join(hit[1])}"
        else:
            row.classification = "does nothing"
            row.reason = "unchanged even where it should act: " + "; ".join(
                s.why for _, s, _ in results[:2]
            )
    log(
        f"stage 3: {runner.n_sessions - n_sessions} sessions in situations, "
        f"{time.perf_counter() - t0:.0f} s"
    )

    for lf in all_leaves:
        row = rows[lf.key]
        if row.changed and not row.classification:
            first = next(t for t in row.tried if not t.endswith(": -") and "error" not in t)
            label, what = first.split(": ", 1)
            row.classification = "acts"
            row.reason = f"changes {what} in {label}"
        if lf.key == "traffic.eidm_params":
            row.classification = "see EIDM table"
            row.reason = (
                "SUMO EIDM attributes, empty by default and refused without "
                "car_follow_model EIDM: audited one by one below"
            )
    return list(rows.values())


EIDM_NOTES = {
    "maxvehpreview": "; in SUMO's MSCFModel_EIDM.cpp (GitHub, 2023) it is parsed but its "
    "member is commented out",
    "vehdynamics": "; in SUMO's MSCFModel_EIDM.cpp (GitHub, 2023) it is read into "
    "myUseVehDynamics, which no car-following code reads",
}
"""What SUMO's source says of EIDM attributes measured to do nothing (SUMO 1.28 wheels)."""


def eidm_audit(runner: Runner, log) -> list[Row]:
    """``traffic.eidm_params``: each EIDM attribute set against the EIDM baseline (idm).

    An attribute that changes nothing at +20 % is tried at -20 %, in a 160 s session and
    at a large move (x 0.25, or 3 for a 0 default).
    """
    sumo = {  # SUMO's defaults (MSCFModel_EIDM.cpp; actionStepLength: the step)
        "stepping": 0.25,
        "tpreview": 4.0,
        "tPersDrive": 3.0,
        "treaction": 0.5,
        "tPersEstimate": 10.0,
        "ccoolness": 0.99,
        "sigmaleader": 0.02,
        "sigmagap": 0.1,
        "sigmaerror": 0.1,
        "jerkmax": 3.0,
        "epsilonacc": 1.0,
        "taccmax": 1.2,
        "Mflatness": 2.0,
        "Mbegin": 0.7,
        "vehdynamics": 0.0,
        "maxvehpreview": 0.0,
        "actionStepLength": 0.1,
    }
    first = {
        "stepping": 0.05,  # +-20 % keeps SUMO's int(step / stepping + 0.5) = 1 iteration
        "ccoolness": 0.8,
        "vehdynamics": 1.0,
        "maxvehpreview": 1.0,
        "actionStepLength": 0.2,
    }  # a multiple of the step
    base = with_keys(load_scenario(RING_YAML).model_dump(mode="json"), SHORT)
    base = set_key(base, "traffic.car_follow_model", "EIDM")
    long = with_keys(base, {"duration_s": 160.0})
    t0 = time.perf_counter()
    b_short, b_long = runner.run([ring_spec(base, "idm"), ring_spec(long, "idm")])
    rows, jobs = {}, []
    for name in EIDM_ATTRIBUTES:
        d = sumo[name]
        x = first.get(name, _sig(1.2 * d))
        rows[name] = Row(f"traffic.eidm_params.{name}", f"(SUMO {d:g})", f"{d:g} -> {x:g}")
        jobs.append((name, base, x, "idm EIDM", b_short))
    res = runner.run(
        [ring_spec(set_key(b, "traffic.eidm_params", {n: x}), "idm") for n, b, x, _, _ in jobs]
    )

    def record(jobs, res):
        for (name, _, x, label, ref), r in zip(jobs, res, strict=True):
            ch = differs(ref, r)
            row = rows[name]
            row.tried.append(f"{label} at {x:g}: {note_of(ch, r)}")
            if ch and not r["error"] and not row.changed:
                row.changed = True
                row.reason = f"changes {','.join(ch)} ({label} at {x:g})"

    record(jobs, res)
    jobs = []
    for name, row in rows.items():
        if row.changed:
            row.classification = "acts"
            continue
        d = sumo[name]
        x = first.get(name, _sig(1.2 * d))
        jobs += [
            (name, base, _sig(0.8 * d) if d else 2.0, "idm EIDM", b_short),
            (name, long, x, "idm EIDM 160 s", b_long),
            (name, base, _sig(0.25 * d) if d else 3.0, "idm EIDM", b_short),
        ]
    res = runner.run(
        [ring_spec(set_key(b, "traffic.eidm_params", {n: x}), "idm") for n, b, x, _, _ in jobs]
    )
    record(jobs, res)
    for row in rows.values():
        if row.classification:
            continue
        if row.changed:
            row.classification = "situational"
            row.reason = "SUMO-side: no effect at +20 % in 60 s; " + row.reason
        else:
            row.classification = "does nothing"
            row.reason = "SUMO's EIDM gives identical trajectories at every value tried"
            row.reason += EIDM_NOTES.get(row.key.rsplit(".", 1)[1], "")
    log(f"eidm: {2 + len(EIDM_ATTRIBUTES) + len(jobs)} sessions, {time.perf_counter() - t0:.0f} s")
    return list(rows.values())


def highway_audit(runner: Runner, log) -> list[Row]:
    """The highway's ``traffic.*``: ``hsc-cosim run`` for 200 s, trajectories compared."""
    t0 = time.perf_counter()
    hw = load_scenario(HIGHWAY_YAML, duration_s=HIGHWAY_DURATION_S)
    defaults = hw.model_dump(mode="json")
    base_argv = [str(CLI), "run", str(HIGHWAY_YAML), "--duration", f"{HIGHWAY_DURATION_S:g}"]
    ph_argv = [str(CLI), "run", str(PHANTOM_YAML), "--duration", f"{HIGHWAY_DURATION_S:g}"]
    ph = load_scenario(PHANTOM_YAML, duration_s=HIGHWAY_DURATION_S).model_dump(mode="json")
    ring_only = {"traffic.density_veh_per_km_lane", "traffic.placement_jitter_m"}
    tl = [lf for lf in leaves(HighwayScenario, hw) if lf.key.startswith("traffic.")]
    rows, specs, plan, baseline_of = [], [], [], {}
    for base, argv, label in (
        (defaults, base_argv, "highway.yaml"),
        (ph, ph_argv, "phantom_highway.yaml"),
    ):
        baseline_of[label] = len(specs)
        specs.append({"kind": "cli", "argv": argv, "condition": None})
        for lf in tl:
            if label == "phantom_highway.yaml" and lf.key not in ring_only:
                continue
            values, reason = perturb(base, lf)
            if not values:
                rows.append(
                    Row(
                        f"{lf.key} (highway)",
                        get_key(defaults, lf.key),
                        classification="skipped",
                        reason=reason,
                    )
                )
                continue
            x = values[0]
            plan.append((lf, label, get_key(base, lf.key), x, len(specs)))
            specs.append(
                {
                    "kind": "cli",
                    "condition": None,
                    "argv": [*argv, "--set", f"{lf.key}={json.dumps(x)}"],
                }
            )
    res = runner.run(specs)
    by_key: dict[str, Row] = {}
    for lf, label, was, x, i in plan:
        b = res[baseline_of[label]]
        ch = differs(b, res[i], ("trajectories.parquet",))
        row = by_key.setdefault(lf.key, Row(f"{lf.key} (highway)", get_key(defaults, lf.key)))
        note = ",".join(ch) if ch else "-"
        if res[i]["error"]:
            note += f" (error: {res[i]['error'][:60]})"
        row.tried.append(f"{label} ({fmt_value(was)} -> {fmt_value(x)}): {note}")
        row.changed = row.changed or bool(ch)
        row.perturbation = row.perturbation or f"{fmt_value(was)} -> {fmt_value(x)}"
    for row in by_key.values():
        if row.changed:
            where = [t.split(" (")[0] for t in row.tried if ": -" not in t]
            if row.key.split()[0] in ring_only and where == ["phantom_highway.yaml"]:
                row.classification = "situational"
                row.reason = "only with network.layout ring (phantom_highway.yaml): changes traj"
            else:
                row.classification, row.reason = "acts", f"changes traj on {where[0]}"
        else:
            row.classification = "does nothing"
            row.reason = "trajectories identical (a key like sigma)"
    log(f"highway: {len(specs)} sessions, {time.perf_counter() - t0:.0f} s")
    return rows + list(by_key.values())


def table(rows: list[Row], title: str) -> str:
    lines = [
        f"## {title}",
        "",
        "| key | value | perturbation | condition(s) tried: tables changed | changed | "
        "classification: reason |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        tried = "; ".join(r.tried) if r.tried else "-"
        lines.append(
            f"| `{r.key}` | {fmt_value(r.default)} | {r.perturbation or '-'} | "
            f"{tried} | {'yes' if r.changed else 'no'} | "
            f"{r.classification}: {r.reason} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/keyaudit"), help="scratch directory")
    ap.add_argument("--workers", type=int, default=WORKERS, help="sessions at a time")
    ap.add_argument("--keep", action="store_true", help="keep the run directories")
    args = ap.parse_args()
    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(f"[{time.perf_counter() - t_start:6.0f} s] {msg}", file=sys.stderr, flush=True)

    runner = Runner(args.out, args.workers)
    try:
        ring = ring_audit(runner, log)
        eidm = eidm_audit(runner, log)
        highway = highway_audit(runner, log)
    finally:
        runner.close()
    wall = time.perf_counter() - t_start
    nothing = [r.key for r in ring + eidm + highway if r.classification == "does nothing"]
    text = (
        f"# Scenario key audit\n\n{runner.n_sessions} sessions, {wall / 60:.1f} min "
        f"({args.workers} at a time). Short ring session: scenarios/ring.yaml, "
        f"participant 1, 60 s, failure at 40 s. Tables: traj = trajectories.parquet, "
        f"ego = ego.parquet, metrics = metrics.json; '-' = identical to the baseline "
        f"of the same condition.\n\n"
        + table(ring, "Ring (Scenario)")
        + "\n"
        + table(eidm, "Ring, traffic.eidm_params (car_follow_model EIDM)")
        + "\n"
        + table(highway, f"Highway traffic.* ({HIGHWAY_DURATION_S:g} s, trajectories)")
        + "\n## Keys that do nothing\n\n"
        + ("\n".join(f"- `{k}`" for k in nothing) if nothing else "none")
        + "\n"
    )
    (args.out / "key_audit.md").write_text(text)
    (args.out / "key_audit.json").write_text(
        json.dumps(
            {
                "wall_s": wall,
                "sessions": runner.n_sessions,
                "rows": [r.__dict__ for r in ring + eidm + highway],
            },
            indent=1,
            default=str,
        )
    )
    if not args.keep:
        shutil.rmtree(runner.runs, ignore_errors=True)
    print(text)


if __name__ == "__main__":
    main()
