"""How the rate a law is asked at changes the drive: the FollowerStopper in NumPy
(``examples/laws.py``) asked once per SUMO step and before every sub-step, against the
built-in law, on the paper's ring (failure off, so every session drives 480 s).

Prints, per traffic seed and condition, each one's platoon speed std (m/s), whether the
jam was dissipated and the ego's braking instances, then the counts of dissipated jams.

Run: ``.venv/bin/python benchmarks/plugin_rates.py [--seeds 501-505] [--out DIR]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # examples.laws, as a user's own module

from hsc_cosim import api  # noqa: E402

FS = "examples.laws:VectorFollowerStopper"
RING = ROOT / "scenarios" / "ring.yaml"
RATES = {
    "built-in": {},
    "plugin, step": {"controller.kind": "plugin", "controller.target": FS},
    "plugin, sub-step": {
        "controller.kind": "plugin",
        "controller.target": FS,
        "controller.rate": "substep",
    },
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="501-505", help="traffic seeds, FIRST-LAST")
    p.add_argument("--out", type=Path, default=None, help="keep the runs here")
    a = p.parse_args()
    first, _, last = a.seeds.partition("-")
    seeds = range(int(first), int(last or first) + 1)
    dissipated = {(c, r): 0 for c in ("automated", "haptic") for r in RATES}
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        print("seed condition  rate              platoon std  dissipated  braking")
        for seed in seeds:
            for condition in ("automated", "haptic"):
                for rate, keys in RATES.items():
                    settings = {"seed": seed, "failure.enabled": False, **keys}
                    where = out / f"{seed}-{condition}-{rate.replace(', ', '-')}"
                    m = api.run(RING, condition, where, settings).metrics
                    dissipated[condition, rate] += bool(m["jam_dissipated"])
                    print(
                        f"{seed:4d} {condition:10s} {rate:17s} {m['platoon_speed_std_mps']:8.3f}"
                        f"  {m['jam_dissipated']!s:10s}  {m['braking_instances']}"
                    )
    for (condition, rate), n in dissipated.items():
        print(f"{condition:10s} {rate:17s} dissipated {n} of {len(seeds)}")


if __name__ == "__main__":
    main()
