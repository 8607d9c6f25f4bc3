"""Traffic calibration: over many traffic seeds, does the jam persist (idm), dissolve (automated)?

Regenerates the tables of docs/calibration.md::

    .venv/bin/python experiments/calibrate_traffic.py --seeds 1-50
    .venv/bin/python experiments/calibrate_traffic.py --seeds 1-10 --grid traffic.accel_mps2=0.6,0.8

Every scenario key can be set (``--set KEY=VALUE``, as ``hsc-cosim run``) and one key swept
(``--grid KEY=V1,V2,...``). Each session runs the default scenario's first 480 s without the
silent failure, in its own process (libsumo: one simulation per process), keeping its metrics
only (``output.keep: metrics``; ``--set output.keep=all`` keeps its files in the temporary
directory until it is removed). A jam *persists*
when a car still stands in the last 30 s of the analysis window (``jam_lifetime_s`` = 405 s).
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from hsc_cosim.analysis.stern import reduction, stern_rows, stern_table

from hsc_cosim.scenario.load import load_scenario, parse_set
from hsc_cosim.session.ring import run_session


def seed_list(text: str) -> list[int]:
    """``1-50`` or ``1,2,7`` -> seeds."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def one(job: tuple[str, tuple[str, ...], str, int]) -> tuple[tuple[str, ...], str, int, dict]:
    scenario, sets, condition, seed = job
    kept = ("output.keep=metrics",)  # the metrics are all it reads (--set output.keep=all)
    ovs = [parse_set(s) for s in (*kept, *sets, "failure.enabled=false", f"seed={seed}")]
    scn = load_scenario(scenario, *ovs)
    with tempfile.TemporaryDirectory() as tmp:
        metrics = run_session(scn, condition, Path(tmp) / "run").metrics
    kept = {k: v for k, v in metrics.items() if k != "warnings"}
    return sets, condition, seed, kept | {"cars": scn.traffic.n_vehicles + 1}


def summary(rows: list[tuple[tuple[str, ...], str, int, dict]], label: str) -> list[str]:
    """Markdown rows: per setting and condition, how often the jam persists, mean metrics."""
    lines = []
    settings = list(dict.fromkeys(r[0] for r in rows))
    for sets in settings:
        for cond in ("idm", "automated"):
            ms = [m for s, c, _, m in rows if s == sets and c == cond]
            if not ms:
                continue
            persists = sum(m["jam_lifetime_s"] == 405.0 for m in ms)

            def mean(key: str, ms: list[dict] = ms) -> str:
                vals = [m[key] for m in ms if m[key] is not None]
                return f"{statistics.fmean(vals):.2f}" if vals else "-"

            lines.append(
                f"| {label(sets)} | {cond} | {len(ms)} | {persists}/{len(ms)} | "
                f"{mean('platoon_speed_std_mps')} | {mean('mean_speed_mps')} | "
                f"{mean('ego_mean_speed_mps')} | {mean('ego_mean_gap_m')} | "
                f"{mean('braking_instances')} | {sum(m['collisions'] or 0 for m in ms)} |"
            )
    return lines


def reductions(rows: list[tuple[tuple[str, ...], str, int, dict]]) -> list[str]:
    """Per setting: one automated car against none (``idm``) on each traffic seed, Stern
    et al. (2018)'s measures as they define them (every car's braking events at the tau
    of the seed's ``idm`` session, kappa per vehicle per km, the speed std of all cars,
    density x speed) and the paper's platoon speed std, each with its mean relative
    change over the seeds and 95 % interval (field: speed std -80.8 %, kappa -98.6 %)."""
    lines = []
    for sets in dict.fromkeys(r[0] for r in rows):
        mine = [r for r in rows if r[0] == sets]
        if {"idm", "automated"} - {r[1] for r in mine}:
            continue
        sessions = [{"experiment": seed, "condition": c, "metrics": m} for _, c, seed, m in mine]
        table = stern_rows(sessions, mine[0][3]["cars"], "idm")
        table["platoon_speed_std_mps"] = [m["platoon_speed_std_mps"] for *_, m in mine]
        tau = table.loc[table["condition"] == "idm", "tau_mps2"]
        lines += [
            "",
            f"{' '.join(sets) or 'default'}: Stern's measures, tau {tau.min():.3f}-"
            f"{tau.max():.3f} m/s² (each seed's idm session):",
            "",
            *stern_table(table, "idm"),
        ]
        change, (lo, hi), n = reduction(table, "platoon_speed_std_mps", "automated", "idm")
        lines.append(
            f"\nplatoon speed std, automated vs idm: {100 * change:+.1f} % "
            f"(95 % CI {100 * lo:+.1f} to {100 * hi:+.1f} %, {n} seeds)"
        )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scenarios/ring.yaml")
    p.add_argument("--seeds", type=seed_list, default=seed_list("1-50"))
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE, as hsc-cosim run")
    p.add_argument("--grid", help="KEY=V1,V2,...: one key swept")
    p.add_argument("--conditions", default="idm,automated")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--per-seed", action="store_true", help="also print every session")
    args = p.parse_args()
    grid: list[tuple[str, ...]] = [tuple(args.set)]
    if args.grid:
        key, _, values = args.grid.partition("=")
        grid = [(*args.set, f"{key}={v}") for v in values.split(",")]
    jobs = [
        (args.scenario, sets, c, s)
        for sets in grid
        for c in args.conditions.split(",")
        for s in args.seeds
    ]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
        rows = list(pool.map(one, jobs))
    print(
        "| setting | condition | sessions | jam persists | platoon std [m/s] | mean v [m/s] "
        "| ego v [m/s] | ego gap [m] | ego brake presses | collisions |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(summary(rows, lambda s: " ".join(s[len(args.set) :]) or "default")))
    print("\n".join(reductions(rows)))
    if args.per_seed:
        for sets, c, s, m in rows:
            shown = {k: v for k, v in m.items() if not isinstance(v, dict)}
            print(
                sets,
                c,
                s,
                {k: round(v, 3) if isinstance(v, float) else v for k, v in shown.items()},
            )


if __name__ == "__main__":
    main()
