"""Play a recorded session back in SUMO: ``hsc-cosim replay RUN_DIR [--gui]``.

Running a run's ``sumo/`` network and routes again plays plain SUMO, not the session
(the equipped cars' speeds came from our chain). The replay puts every car, each step,
where the run recorded it (its ``trajectories`` table, as the manifest lists it) in a
SUMO of the run's own network (:class:`hsc_cosim.sumo_bridge.ReplayBridge`): in sumo-gui
to watch it (paced by ``speed`` times real time), or headless to check that SUMO has
every car where it was recorded. Nothing is written into the run directory (its manifest
stays whole, and ``--force`` can still replace it).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hsc_cosim.files import read_table, verify_run


def replay(run_dir: str | os.PathLike, gui: bool = False, speed: float | None = None,
           every: int = 1) -> dict:  # fmt: skip
    """Replay the run in ``run_dir``; return the steps played and, headless, the largest
    distance between a car's recorded and replayed position [m].

    ``every``: play every n-th recorded step (a long run, watched quickly).
    ``ValueError`` (one line) for a directory that is not a complete run.
    """
    from hsc_cosim.sumo_bridge import ReplayBridge

    run = Path(run_dir)
    info, reason = verify_run(run)
    if reason is not None:
        raise ValueError(f"{run}: not a complete run to replay ({reason})")
    nets = sorted((run / "sumo").glob("*.net.xml"))
    if not nets:
        raise ValueError(f"{run}/sumo: no network to replay on")
    traj = read_table(run, "trajectories", info)
    scn = info["scenario"]
    lengths = {}
    if "is_ego" in traj:  # the equipped cars' length is the vehicle's, the others' the traffic's
        for vid, ego in traj.drop_duplicates("veh_id")[["veh_id", "is_ego"]].itertuples(
                index=False):  # fmt: skip
            lengths[str(vid)] = scn["vehicle" if ego else "traffic"]["length_m"]
    times = np.sort(traj["t_s"].unique())[::max(1, every)]
    step_s = float(scn["step_length_s"]) * max(1, every)
    scratch = tempfile.TemporaryDirectory(prefix="hsc-cosim-replay-")  # never the run's
    bridge = ReplayBridge(nets[0], step_s, Path(scratch.name) / "replay.log", gui)
    worst, wall0 = 0.0, time.perf_counter()
    try:
        groups = traj[traj["t_s"].isin(times)].groupby("t_s", sort=True)
        for k, (_, now) in enumerate(groups):
            ids = now["veh_id"].astype(str).tolist()
            xy = now[["x_m", "y_m"]].to_numpy(dtype=float)
            bridge.place(ids, xy[:, 0], xy[:, 1], np.full(len(ids), np.nan),
                         now["speed_mps"].to_numpy(dtype=float), lengths)  # fmt: skip
            bridge.step()
            if not gui:
                worst = max(worst, float(np.max(np.hypot(*(bridge.positions(ids) - xy).T))))
            if speed:
                time.sleep(max(0.0, wall0 + (k + 1) * step_s / speed - time.perf_counter()))
    finally:
        bridge.close()
        scratch.cleanup()
    return {"steps": len(times), "max_position_error_m": None if gui else worst}
