"""Paper versus simulation: run a participant population through the three conditions.

``python docs/paper_table.py [--participants 24] [--population-seed 1] [--workers 2]
[--out DIR] [--set key.path=value ...]`` runs every participant x condition session of
``scenarios/ring.yaml`` in worker processes (one libsumo each) and prints the README's
table: the paper's findings (section IV) beside the simulated ones.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONDITIONS = ("manual", "haptic", "automated")


def _nested(data: dict, dotted: str, value: object) -> None:
    *head, last = dotted.split(".")
    for key in head:
        data = data.setdefault(key, {})
    data[last] = value


def _one(job: tuple[dict, str, Path]) -> dict:
    from hsc_cosim.config import scenario_from_dict
    from hsc_cosim.runner import run_session

    data, condition, out = job
    scn = scenario_from_dict(data)
    return run_session(scn, condition, out).metrics


def run_population(
    participants: int,
    population_seed: int,
    out: Path,
    workers: int,
    sets: list[str],
    conditions: tuple[str, ...] = CONDITIONS,
) -> dict[str, list[dict]]:
    """Metrics of every session, per condition in participant order."""
    data = yaml.safe_load((ROOT / "scenarios" / "ring.yaml").read_text())
    for item in sets:
        key, _, value = item.partition("=")
        _nested(data, key, yaml.safe_load(value))
    _nested(data, "population.seed", population_seed)
    jobs = []
    for k in range(1, participants + 1):
        for c in conditions:
            jobs.append(({**data, "participant": k}, c, out / f"p{population_seed}-{k:02d}-{c}"))
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(_one, jobs))
    per = {c: [] for c in conditions}
    for (_, c, _), m in zip(jobs, results, strict=True):
        per[c].append(m)
    return per


def _mean(ms: list[dict], key: str) -> str:
    vals = [m[key] for m in ms if m[key] is not None]
    return f"{np.mean(vals):.2f}" if vals else "-"


def table(per: dict[str, list[dict]]) -> str:
    """Markdown table: paper finding beside the simulation, per condition."""
    n = len(per["manual"])
    man, hap, aut = (per[c] for c in CONDITIONS)

    def count(ms: list[dict], key: str, value: object = True) -> int:
        return sum(m[key] == value for m in ms)

    rows = [
        ("jam not dissipated by 480 s", "9/24, 2/24, 0/24",
         ", ".join(f"{count(ms, 'jam_dissipated', False)}/{n}" for ms in (man, hap, aut))),
        ("jam lifetime [s], mean", "A < H < M",
         ", ".join(_mean(ms, "jam_lifetime_s") for ms in (man, hap, aut))),
        ("ego speed std [m/s], mean", "A < H < M",
         ", ".join(_mean(ms, "ego_speed_std_mps") for ms in (man, hap, aut))),
        ("platoon speed std [m/s], mean", "A < H < M",
         ", ".join(_mean(ms, "platoon_speed_std_mps") for ms in (man, hap, aut))),
        ("braking instances, mean", "H, A < M",
         ", ".join(_mean(ms, "braking_instances") for ms in (man, hap, aut))),
        ("throughput [veh/min], mean", "M = H < A",
         ", ".join(_mean(ms, "throughput_veh_per_min") for ms in (man, hap, aut))),
        ("mean speed [m/s]", "about 4 or less",
         ", ".join(_mean(ms, "mean_speed_mps") for ms in (man, hap, aut))),
        ("collision after the failure (H, A)", "0/24, 5/24",
         f"{count(hap, 'collision_after_failure')}/{n}, "
         f"{count(aut, 'collision_after_failure')}/{n}"),
        ("min gap 15 s after failure [m] (H, A)", "H > A",
         f"{_mean(hap, 'min_gap_after_failure_m')}, {_mean(aut, 'min_gap_after_failure_m')}"),
        ("reaction time after failure [s] (H, A)", "not reported",
         f"{_mean(hap, 'reaction_time_s')}, {_mean(aut, 'reaction_time_s')}"),
        ("sessions with teleports or traffic collisions", "-",
         str(sum(m["teleports"] > 0 for c in CONDITIONS for m in per[c]))),
    ]
    lines = ["| metric (manual, haptic, automated) | paper | simulation |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=24)
    ap.add_argument("--population-seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "paper_table")
    ap.add_argument("--set", action="append", default=[], help="key.path=value override")
    ap.add_argument("--json", type=Path, help="also write every session's metrics here")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    a = ap.parse_args()
    conditions = tuple(a.conditions.split(","))
    per = run_population(a.participants, a.population_seed, a.out, a.workers, a.set, conditions)
    if a.json:
        a.json.write_text(json.dumps(per, indent=1))
    if conditions != CONDITIONS:
        for c, ms in per.items():
            kept = sum(not m["jam_dissipated"] for m in ms)
            print(f"{c}: not dissipated {kept}/{len(ms)}, mean v {_mean(ms, 'mean_speed_mps')}")
        return
    print(f"population seed {a.population_seed}, {a.participants} participants")
    print(table(per))


if __name__ == "__main__":
    main()
