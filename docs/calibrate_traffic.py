"""Sweep the traffic's IDM accel: does the jam persist (idm) and dissipate (automated)?

Regenerates the table in docs/calibration.md::

    .venv/bin/python docs/calibrate_traffic.py --accel 0.6 0.7 0.75 0.8 0.9 --seeds 1 2 3

Each cell runs one full session in its own process (libsumo: one simulation per process).
"""

from __future__ import annotations

import argparse
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from hsc_cosim.config import load_scenario
from hsc_cosim.runner import run_session


def _one(job: tuple[str, float, str, int, dict]) -> tuple[float, str, int, dict]:
    scenario, accel, condition, seed, extra = job
    base = load_scenario(scenario, seed=seed)
    data = base.model_dump()
    data["traffic"]["accel_mps2"] = accel
    data["failure"]["enabled"] = False  # the traffic's calibration: the 480 s before it
    for dotted, value in extra.items():
        section, key = dotted.split(".")
        data[section][key] = value
    scn = type(base).model_validate(data)
    with tempfile.TemporaryDirectory() as tmp:
        res = run_session(scn, condition, Path(tmp) / "run")
    return accel, condition, seed, res.metrics


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scenarios/ring.yaml")
    p.add_argument("--accel", type=float, nargs="+", default=[0.6, 0.7, 0.75, 0.8, 0.9])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--set", nargs="*", default=[], help="section.key=value overrides")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    extra = {k: float(v) for k, v in (s.split("=") for s in args.set)}
    jobs = [
        (args.scenario, a, c, s, extra)
        for a in args.accel
        for c in ("idm", "automated")
        for s in args.seeds
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_one, jobs))
    print_summary(args.accel, results)
    print()
    print(
        "| accel [m/s²] | condition | seed | first-free lifetime [s] | jam lifetime [s] "
        "| platoon std [m/s] |"
    )
    print("|---|---|---|---|---|---|")
    for a, c, s, m in results:
        print(
            f"| {a:.3f} | {c} | {s} | {m['jam_lifetime_first_free_s']:.1f} | "
            f"{m['jam_lifetime_s']:.1f} | {m['platoon_speed_std_mps']:.3f} |"
        )


def print_summary(accels: list[float], results: list[tuple[float, str, int, dict]]) -> None:
    """One row per accel and condition: how often the jam persists, mean metrics."""
    print(
        "| accel [m/s²] | condition | sessions | jam persists (sustained = 405 s) "
        "| paper lifetime = 405 s | platoon std [m/s] | mean v [m/s] | ego gap [m] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for a in accels:
        for c in ("idm", "automated"):
            ms = [m for a2, c2, _, m in results if a2 == a and c2 == c]
            n = len(ms)
            persists = sum(m["jam_lifetime_s"] == 405.0 for m in ms)
            paper = sum(m["jam_lifetime_first_free_s"] == 405.0 for m in ms)
            std, v, gap = (
                sum(m[k] for m in ms) / n
                for k in ("platoon_speed_std_mps", "mean_speed_mps", "ego_mean_gap_m")
            )
            print(
                f"| {a:.3f} | {c} | {n} | {persists}/{n} | {paper}/{n} | {std:.2f} | "
                f"{v:.2f} | {gap:.2f} |"
            )


if __name__ == "__main__":
    main()
