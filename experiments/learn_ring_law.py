"""Learn a target-speed law for the ring's automated ego, then test it on unseen traffic.

The worked example of docs/learning.md. The policy is ``examples.learned_law:LearnedLaw``
(six numbers: a saturating function of the gap, the own speed and the closing speed); a
cross-entropy method in NumPy searches them. Every candidate is run as a user runs a
session (:func:`hsc_cosim.api.run`, ``controller.kind: plugin``, the paper's ring in the
``automated`` condition without the silent failure) on the TRAINING traffic seeds, in
``--workers`` processes (libsumo: one simulation per process), and scored by the paper's
metrics (:data:`WEIGHTS`). The best law is then evaluated in two studies
(:func:`hsc_cosim.api.study`, ``--grid seed=...``) on the TEST seeds, which training never
saw, against ``idm`` (no automation), the built-in FollowerStopper and the PI with
saturation. Run from the repository root::

    .venv/bin/python experiments/learn_ring_law.py --out results/learn-ring
    .venv/bin/python experiments/learn_ring_law.py --stage evaluate \\
        --params examples/learned_law.json --out results/learn-ring-eval

``--out`` receives ``learned_law.json`` (the params and how they were found),
``history.csv`` (every candidate's cost), the two studies (``study-learned``,
``study-builtin``, each with its report and figures), ``evaluation.md`` (the table) and
``figures/``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NoReturn

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "ring.yaml"
TARGET = "examples.learned_law:LearnedLaw"
MARK = "learn.json"  # what this script made (so --force may replace it)

BOX = {  # each learned number's search interval
    "u_mps": (4.0, 7.0),
    "gap0_m": (3.0, 12.0),
    "headway_s": (0.0, 2.0),
    "closing_s": (0.0, 4.0),
    "width_m": (0.5, 10.0),
    "rise_s": (0.0, 10.0),
}
WEIGHTS = {  # cost of one session = sum of weight * term (lower is better)
    "platoon_speed_std_mps": 1.0,  # the platoon's speed spread after the transient [m/s]
    "braking_instances": 0.05,  # the ego's brake presses in the window
    "speed_deficit_mps": 1.0,  # how far the mean speed falls below SPEED_FLOOR_MPS
    "jam_undissipated": 2.0,  # 1 if a car still stands in the window's last 30 s
    "gap_deficit_m": 2.0,  # how far the ego's least gap falls below GAP_FLOOR_M
    "collisions": 10.0,
    "takeover": 5.0,  # 1 if the supervising driver took the car over
}
SPEED_FLOOR_MPS = 4.5  # a law must not buy a small spread by crawling (idm: about 3.5 m/s)
GAP_FLOOR_M = 3.0
TRANSIENT_S = 75.0  # the scenario's metrics.transient_s: the window starts there
COMPARED = ("follower_stopper", "pi_saturation")


def seed_list(text: str) -> list[int]:
    """``1-4`` or ``1,2,7`` -> seeds (an argparse type)."""
    try:
        out: list[int] = []
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            out += list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: seeds as A-B or A,B,...") from None
    if not out or min(out) < 0 or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r}: distinct non-negative seeds")
    return out


def law_settings(params: dict, seed: int, duration_s: float) -> dict:
    """The scenario keys of one session of the law ``params`` (``--set`` as a mapping)."""
    keys = {"seed": seed, "duration_s": duration_s, "failure.enabled": False}
    keys |= {"controller.kind": "plugin", "controller.target": TARGET}
    return keys | {f"controller.params.{k}": float(v) for k, v in params.items()}


def takeover_s(run_dir: Path) -> float | None:
    """When the synthetic supervisor took the automated car over (None: never).

    While the automation drives, the active pedals servo to its targets and the pedal
    forces of a foot are not defined (NaN in ``ego``); once the driver intervenes
    (:func:`hsc_cosim.models.driver.hazard`: closing in below their alarm time to
    collision without slowing) their foot drives for the rest of the session."""
    import pandas as pd

    ego = pd.read_parquet(run_dir / "ego.parquet", columns=["t_s", "accelerator_force_n"])
    driven = ego["t_s"][np.isfinite(ego["accelerator_force_n"])]
    return float(driven.iloc[0]) if len(driven) else None


def least_gap_m(run_dir: Path, transient_s: float) -> float:
    """The ego's least bumper-to-bumper gap after the transient."""
    import pandas as pd

    ego = pd.read_parquet(run_dir / "ego.parquet", columns=["t_s", "gap_m"])
    return float(ego["gap_m"][ego["t_s"] >= transient_s].min())


def terms(m: dict, run_dir: Path) -> dict:
    """The cost's terms (:data:`WEIGHTS`) of one session from its metrics and files."""
    took = takeover_s(run_dir)
    return {
        "platoon_speed_std_mps": m["platoon_speed_std_mps"],
        "braking_instances": m["braking_instances"],
        "speed_deficit_mps": max(0.0, SPEED_FLOOR_MPS - m["mean_speed_mps"]),
        "jam_undissipated": float(not m["jam_dissipated"]),
        "gap_deficit_m": max(0.0, GAP_FLOOR_M - least_gap_m(run_dir, TRANSIENT_S)),
        "collisions": m["collisions"],
        "takeover": float(took is not None),
    }


def session_cost(job: tuple[dict, int, float]) -> tuple[float, bool]:
    """One training session of a candidate (in a worker process): its cost, and whether
    the supervisor took the car over."""
    from hsc_cosim import api

    params, seed, duration_s = job
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        result = api.run(SCENARIO, "automated", run, law_settings(params, seed, duration_s))
        parts = terms(result.metrics, run)
    return sum(WEIGHTS[k] * float(v) for k, v in parts.items()), bool(parts["takeover"])


def to_params(x: np.ndarray) -> dict:
    """A point of the unit cube as the law's params (rounded: they are printed and saved)."""
    return {
        k: round(lo + float(u) * (hi - lo), 4)
        for u, (k, (lo, hi)) in zip(x, BOX.items(), strict=True)
    }


def train(a: argparse.Namespace, pool: ProcessPoolExecutor) -> dict:
    """The cross-entropy method: sample a population around the mean, keep the elite,
    refit mean and spread to it; the best candidate ever seen wins."""
    rng = np.random.default_rng(a.rng_seed)
    mean, spread = np.full(len(BOX), 0.5), np.full(len(BOX), 0.3)
    best: tuple[float, dict] = (math.inf, {})
    rows, start = [], time.perf_counter()
    for it in range(1, a.iterations + 1):
        pop = np.clip(mean + spread * rng.standard_normal((a.population, len(BOX))), 0.0, 1.0)
        cands = [to_params(x) for x in pop]
        jobs = [(p, s, a.duration_s) for p in cands for s in a.train_seeds]
        done = np.array(list(pool.map(session_cost, jobs))).reshape(len(cands), -1, 2)
        costs, took = done[:, :, 0].mean(axis=1), done[:, :, 1].sum(axis=1).astype(int)
        order = np.argsort(costs)
        elite = pop[order[: a.elite]]
        mean, spread = elite.mean(axis=0), elite.std(axis=0) + 0.02
        if costs[order[0]] < best[0]:
            best = (float(costs[order[0]]), cands[order[0]])
        rows += [
            {"iteration": it, **p, "cost": float(c), "takeovers": int(k)}
            for p, c, k in zip(cands, costs, took, strict=True)
        ]
        print(
            f"iteration {it}/{a.iterations}: best {costs[order[0]]:.3f}, elite mean "
            f"{costs[order[: a.elite]].mean():.3f}, best so far {best[0]:.3f} "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    return {
        "target": TARGET,
        "params": best[1],
        "training": {
            "cost": best[0],
            "train_seeds": a.train_seeds,
            "iterations": a.iterations,
            "population": a.population,
            "elite": a.elite,
            "rng_seed": a.rng_seed,
            "duration_s": a.duration_s,
            "sessions": len(rows) * len(a.train_seeds),
            "wall_time_s": round(time.perf_counter() - start, 1),
            "workers": a.workers,
            "box": BOX,
            "weights": WEIGHTS,
            "speed_floor_mps": SPEED_FLOOR_MPS,
            "gap_floor_m": GAP_FLOOR_M,
        },
        "history": rows,
    }


def run_studies(params: dict, a: argparse.Namespace) -> tuple[Path, Path]:
    """The learned law (and ``idm``) in one study, the built-in laws in another, every
    session once per test seed (``--grid seed=...``); their directories."""
    from hsc_cosim import api

    base = {"duration_s": a.duration_s, "failure.enabled": False}
    learned, builtin = a.out / "study-learned", a.out / "study-builtin"
    keys = law_settings(params, a.test_seeds[0], a.duration_s)
    keys.pop("seed")
    common = {"participants": 1, "workers": a.workers, "force": a.force}
    api.study(
        SCENARIO,
        learned,
        keys,
        conditions=["idm", "automated"],
        grid={"seed": a.test_seeds},
        **common,
    )
    api.study(
        SCENARIO,
        builtin,
        base,
        conditions=["automated"],
        grid={"seed": a.test_seeds, "controller.kind": list(COMPARED)},
        **common,
    )
    return learned, builtin


def session_table(learned: Path, builtin: Path):
    """Every test session: its law (``idm``, ``learned``, a built-in's kind), seed,
    metrics, least gap and supervisor takeover."""
    import pandas as pd

    a = pd.read_csv(learned / "metrics.csv")
    a["law"] = np.where(a["condition"] == "idm", "idm", "learned")
    b = pd.read_csv(builtin / "metrics.csv")
    b["law"] = b["controller.kind"]
    a["dir"] = [learned / "runs" / s for s in a["session"]]
    b["dir"] = [builtin / "runs" / s for s in b["session"]]
    t = pd.concat([a, b], ignore_index=True)
    if (t["status"] != "ok").any():
        bad = t.loc[t["status"] != "ok", "session"].tolist()
        raise SystemExit(f"learn_ring_law: sessions failed: {', '.join(bad)}")
    t["least_gap_m"] = [least_gap_m(d, TRANSIENT_S) for d in t["dir"]]
    t["takeover_s"] = [
        takeover_s(d) if c != "idm" else None for d, c in zip(t["dir"], t["law"], strict=True)
    ]
    return t


def summary(t) -> list[dict]:
    """Per law: the jam's dissipation count, the means, and the platoon speed std's change
    against ``idm`` on the same seed with its 95 % t interval."""
    from hsc_cosim.analysis.paired import change_ci, relative_change

    idm = t[t["law"] == "idm"].set_index("seed")["platoon_speed_std_mps"]
    out = []
    for law in ("idm", "learned", *COMPARED):
        g = t[t["law"] == law]
        rel = relative_change(
            g["platoon_speed_std_mps"].to_numpy(), idm.reindex(g["seed"]).to_numpy()
        )
        lo, hi = change_ci(rel, "platoon_speed_std_mps")
        out.append(
            {
                "law": law,
                "n": len(g),
                "dissipated": int(g["jam_dissipated"].astype(bool).sum()),
                "std": g["platoon_speed_std_mps"].mean(),
                "change": float(np.mean(rel)),
                "ci": (lo, hi),
                "brakings": g["braking_instances"].mean(),
                "speed": g["mean_speed_mps"].mean(),
                "gap": g["ego_mean_gap_m"].mean(),
                "least_gap": g["least_gap_m"].min(),
                "collisions": int(g["collisions"].sum()),
                "takeovers": int(g["takeover_s"].notna().sum()) if law != "idm" else None,
            }
        )
    return out


LABELS = {
    "idm": "idm (no automation)",
    "learned": "learned law (plug-in)",
    "follower_stopper": "follower_stopper",
    "pi_saturation": "pi_saturation",
}


def table(rows: list[dict]) -> list[str]:
    """The evaluation as Markdown rows."""
    lines = [
        "| law | jam dissipated | platoon speed std [m/s] | change vs idm [95 % CI] | "
        "ego brakings | mean speed [m/s] | ego gap [m] | least ego gap [m] | collisions | "
        "takeovers |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ch = (
            "-"
            if r["law"] == "idm"
            else f"{100 * r['change']:+.1f} % [{100 * r['ci'][0]:+.1f}, {100 * r['ci'][1]:+.1f}]"
        )
        presses = "-" if math.isnan(r["brakings"]) else f"{r['brakings']:.2f}"  # idm: no pedals
        lines.append(
            f"| {LABELS[r['law']]} | {r['dissipated']}/{r['n']} | {r['std']:.3f} | {ch} | "
            f"{presses} | {r['speed']:.2f} | {r['gap']:.2f} | {r['least_gap']:.2f} | "
            f"{r['collisions']} | {'-' if r['takeovers'] is None else r['takeovers']} |"
        )
    return lines


def figures(t, history: list[dict] | None, out: Path) -> list[Path]:
    """The platoon speed std per law and seed (and the learning curve, after training)."""
    from hsc_cosim.analysis.style import (
        CONDITION_COLOURS,
        CONTROLLER_COLOURS,
        plt,
        save_figure,
    )

    colours = {"idm": CONDITION_COLOURS["idm"], "learned": CONTROLLER_COLOURS["plugin"]}
    colours |= {k: CONTROLLER_COLOURS[k] for k in COMPARED}
    fig, ax = plt.subplots(figsize=(4.8, 3.0))
    for i, law in enumerate(LABELS):
        y = t.loc[t["law"] == law, "platoon_speed_std_mps"].to_numpy()
        x = i + np.linspace(-0.15, 0.15, len(y)) if len(y) > 1 else np.full(len(y), float(i))
        ax.scatter(x, y, s=9, color=colours[law], alpha=0.7)
        ax.hlines(y.mean(), i - 0.3, i + 0.3, color=colours[law], lw=1.6)
    ax.set_xticks(range(len(LABELS)), [k.replace("_", "\n") for k in LABELS])
    ax.set_ylabel("platoon speed std [m/s]")
    ax.set_ylim(bottom=0)
    paths = [save_figure(fig, out / "figures" / "learning_speed_std.png")]
    if history:
        fig, ax = plt.subplots(figsize=(4.8, 3.0))
        its = np.array([h["iteration"] for h in history])
        cost = np.array([h["cost"] for h in history])
        ax.scatter(its, cost, s=6, color="0.6", label="candidate")
        best = [cost[its <= i].min() for i in np.unique(its)]
        ax.plot(np.unique(its), best, color=colours["learned"], marker="o", label="best so far")
        ax.set_xlabel("iteration")
        ax.set_ylabel("training cost (mean over seeds)")
        ax.set_yscale("log")
        ax.legend()
        paths.append(save_figure(fig, out / "figures" / "learning_curve.png"))
    return paths


def evaluate(found: dict, a: argparse.Namespace) -> list[str]:
    """Both studies, the table (printed and written to ``evaluation.md``) and figures."""
    start = time.perf_counter()
    learned, builtin = run_studies(found["params"], a)
    t = session_table(learned, builtin)
    lines = table(summary(t))
    wall = time.perf_counter() - start
    figures(t, found.get("history"), a.out)
    seeds = f"{a.test_seeds[0]}-{a.test_seeds[-1]}" if len(a.test_seeds) > 2 else a.test_seeds
    head = [
        f"Test seeds {seeds} ({len(a.test_seeds)}), {a.duration_s:g} s without the failure, "
        f"params {json.dumps(found['params'])}; {wall:.0f} s on {a.workers} workers "
        f"({os.cpu_count()} cores).",
        "",
    ]
    (a.out / "evaluation.md").write_text("\n".join(head + lines) + "\n")
    t.drop(columns=["dir"]).to_csv(a.out / "test_sessions.csv", index=False)
    return head + lines


def check(a: argparse.Namespace) -> dict | None:
    """One line and exit status 2 for arguments that cannot run (before anything runs);
    the law of ``--params``, checked as a session checks a plug-in."""

    def refuse(msg: str) -> NoReturn:
        print(f"learn_ring_law: {msg}", file=sys.stderr)
        raise SystemExit(2)

    if a.duration_s < TRANSIENT_S + 30.0:
        refuse(f"--duration-s {a.duration_s:g}: at least 105 s (the 75 s transient + 30 s)")
    if not 1 <= a.elite <= a.population:
        refuse(f"--elite {a.elite}: between 1 and --population ({a.population})")
    if a.iterations < 1 or a.workers < 1:
        refuse("--iterations and --workers: at least 1")
    if a.stage != "evaluate" and set(a.train_seeds) & set(a.test_seeds):
        common = sorted(set(a.train_seeds) & set(a.test_seeds))
        refuse(f"--test-seeds: {common} are training seeds too (test on unseen traffic)")
    if (a.stage == "evaluate") != (a.params is not None):
        refuse("--params FILE (a learned_law.json): exactly with --stage evaluate")
    if a.out.exists() and any(a.out.iterdir()):
        if not a.force:
            refuse(f"--out {a.out}: not empty (--force replaces what this script wrote)")
        if not (a.out / MARK).is_file():
            refuse(f"--out {a.out}: not made by this script (no {MARK}): not replaced")
    if a.params is None:
        return None
    from hsc_cosim.models.plugins import PluginError, try_law

    try:
        found = json.loads(a.params.read_text())
        params = found["params"]
        target = found.get("target", TARGET)
    except (OSError, ValueError, KeyError, TypeError) as err:
        refuse(f"--params {a.params}: not a learned_law.json ({type(err).__name__}: {err})")
    if target != TARGET or not isinstance(params, dict):
        refuse(f"--params {a.params}: the params of {TARGET} (this file: {target})")
    try:
        try_law(TARGET, params)
    except PluginError as err:
        refuse(f"--params {a.params}: {err}")
    return found


OUTPUTS = (
    "learned_law.json",
    "history.csv",
    "evaluation.md",
    "test_sessions.csv",
    *(f"figures/{n}.{e}" for n in ("learning_speed_std", "learning_curve") for e in ("png", "pdf")),
)
"""The files this script writes into ``--out`` (``--force`` deletes these only; the
studies replace their own directories)."""


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--stage",
        choices=("all", "train", "evaluate"),
        default="all",
        help="train, test, or both (default)",
    )
    ap.add_argument(
        "--train-seeds", type=seed_list, default=seed_list("1-4"), help="A-B or A,B,..."
    )
    ap.add_argument(
        "--test-seeds",
        type=seed_list,
        default=seed_list("1001-1020"),
        help="unseen traffic: none of the training seeds",
    )
    ap.add_argument("--iterations", type=int, default=8, help="of the cross-entropy method")
    ap.add_argument("--population", type=int, default=12, help="candidates per iteration")
    ap.add_argument("--elite", type=int, default=4, help="candidates the next mean is fit to")
    ap.add_argument("--rng-seed", type=int, default=0, help="the search's own generator")
    ap.add_argument("--duration-s", type=float, default=480.0, help="session length [s]")
    ap.add_argument("--workers", type=int, default=2, help="parallel sessions")
    ap.add_argument("--params", type=Path, help="evaluate: a learned_law.json to test")
    ap.add_argument("--out", type=Path, default=Path("results/learn-ring"), help="output directory")
    ap.add_argument("--force", action="store_true", help="replace what this script wrote")
    return ap


def main() -> None:
    a = parser().parse_args()
    found = check(a)
    for name in OUTPUTS if a.force else ():
        (a.out / name).unlink(missing_ok=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / MARK).write_text(json.dumps({"argv": sys.argv[1:]}) + "\n")
    if a.stage != "evaluate":
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(a.workers, mp_context=ctx) as pool:
            found = train(a, pool)
        saved = {k: v for k, v in found.items() if k != "history"}
        (a.out / "learned_law.json").write_text(json.dumps(saved, indent=2) + "\n")
        cols = ["iteration", *BOX, "cost", "takeovers"]
        rows = [",".join(str(h[c]) for c in cols) for h in found["history"]]
        (a.out / "history.csv").write_text("\n".join([",".join(cols), *rows]) + "\n")
        print(f"learned: {json.dumps(found['params'])} -> {a.out / 'learned_law.json'}")
    if a.stage != "train":
        print("\n".join(evaluate(found, a)))


if __name__ == "__main__":
    main()
