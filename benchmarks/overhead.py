"""Co-simulation overhead: the ``idm`` session versus the ``automated`` one, side by side.

Both run the same ring network and cars for the same simulated time (default 3600 s)
in this process, alternating, ``--repeat`` times each; the best of each is compared.

- bare: ``run_session(..., "idm")``: the session engine with every car SUMO-driven (the
  ring's sensor every step, SUMO's FCD converted to the same ``trajectories.parquet``);
- co-simulation: ``run_session(..., "automated")``: the same plus the ego chain every
  step (FollowerStopper, PIDs, pedals and powertrain at ``substep_s``) and its speed set.

Both write the ego's file, the metrics and run.json. Target: ratio <= 1.5.
Run: ``make bench`` or ``.venv/bin/python benchmarks/overhead.py``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.session.ring import run_session

ROOT = Path(__file__).resolve().parents[1]


def timed_session(scn, condition: str, out: Path) -> float:
    t0 = time.perf_counter()
    run_session(scn, condition, out)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "ring.yaml"))
    p.add_argument("--duration", type=float, default=3600.0)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    scn = load_scenario(args.scenario, duration_s=args.duration)
    # the whole duration under automation: no silent failure ending the session early
    scn = scn.model_copy(update={"failure": scn.failure.model_copy(update={"enabled": False})})
    bare_t, co_t = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            bare_t.append(timed_session(scn, "idm", Path(tmp) / f"bare{i}"))
            co_t.append(timed_session(scn, "automated", Path(tmp) / f"cosim{i}"))
    b, c = min(bare_t), min(co_t)
    print(
        f"simulated {args.duration:.0f} s, {scn.n_steps} SUMO steps, "
        f"{scn.substeps} co-simulation sub-steps per step, best of {args.repeat}"
    )
    print(f"idm (bare)     : {b:7.3f} s wall  {args.duration / b:8.0f} sim-s per wall-s")
    print(f"co-simulation  : {c:7.3f} s wall  {args.duration / c:8.0f} sim-s per wall-s")
    print(f"ratio co-simulation / bare = {c / b:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
