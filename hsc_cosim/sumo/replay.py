"""Play a recorded session back in SUMO: ``hsc-cosim replay RUN_DIR [--gui]``.

Running a run's ``sumo/`` network and routes again plays plain SUMO, not the session
(the equipped cars' speeds came from our chain). The replay puts every car, each step,
where the run recorded it (its ``trajectories`` table, as the manifest lists it) in a
SUMO of the run's own network (:class:`hsc_cosim.sumo.bridge.ReplayBridge`), verified
first (:func:`run_network`): in sumo-gui to watch it (paced by ``speed`` times real
time), or headless to check that SUMO has every car where it was recorded. Nothing is
written into the run directory (its manifest stays whole, and ``--force`` can still
replace it).
"""

from __future__ import annotations

import os
import stat
import tempfile
import time
from pathlib import Path

import numpy as np

from hsc_cosim.storage.atomic import sha256
from hsc_cosim.storage.rundir import (
    listed,
    read_table,
    recording_period_s,
    run_file,
    verify_run,
)


def replay(
    run_dir: str | os.PathLike, gui: bool = False, speed: float | None = None, every: int = 1
) -> dict:
    """Replay the run in ``run_dir``; return the steps played and, headless, the largest
    distance between a car's recorded and replayed position [m].

    ``every``: play every n-th recorded step (a long run, watched quickly).
    ``ValueError`` (one line) for a directory that is not a complete run, or whose
    network is not the one it drove on (:func:`run_network`).
    """
    from hsc_cosim.sumo.bridge import ReplayBridge

    run = Path(run_dir)
    info, reason = verify_run(run)
    if reason is not None:
        raise ValueError(f"{run}: not a complete run to replay ({reason})")
    listed(run, "trajectories", info)  # a run that kept its metrics only says so first
    net = run_network(run, info)
    traj = read_table(run, "trajectories", info)
    traj = traj[traj["veh_id"].notna()]  # an empty step as an earlier recording wrote it
    if traj.empty:
        raise ValueError(f"{run}: no vehicle was recorded: nothing to replay")
    scn = info["scenario"]
    lengths = {}
    if "is_ego" in traj and "traffic" in scn:  # the ring's and the highway's own cars: the
        firsts = traj.drop_duplicates("veh_id")  # equipped cars' length is the vehicle's,
        for vid, ego in zip(firsts["veh_id"], firsts["is_ego"], strict=True):  # the others'
            lengths[str(vid)] = scn["vehicle" if ego else "traffic"]["length_m"]  # the traffic's
    step_s = recording_period_s(info)  # the recorded rows' period
    t_s = traj["t_s"].to_numpy(dtype=float)
    k = np.rint((t_s - t_s.min()) / step_s).astype(np.int64)  # every step, with a car or not
    frames = range(0, int(k.max()) + 1, max(1, every))
    rows = {int(i): g for i, g in traj.groupby(k, sort=True)}
    scratch = tempfile.TemporaryDirectory(prefix="hsc-cosim-replay-")  # never the run's
    bridge = ReplayBridge(net, step_s * max(1, every), Path(scratch.name) / "replay.log", gui)
    worst, wall0 = 0.0, time.perf_counter()
    nobody = traj.iloc[:0]
    try:
        for n, frame in enumerate(frames):
            now = rows.get(frame, nobody)
            ids = now["veh_id"].astype(str).tolist()
            xy = now[["x_m", "y_m"]].to_numpy(dtype=float)
            bridge.place(
                ids,
                xy[:, 0],
                xy[:, 1],
                np.full(len(ids), np.nan),
                now["speed_mps"].to_numpy(dtype=float),
                lengths,
            )
            bridge.step()
            if not gui and ids:
                worst = max(worst, float(np.max(np.hypot(*(bridge.positions(ids) - xy).T))))
            if speed:
                wait = wall0 + (n + 1) * step_s * max(1, every) / speed - time.perf_counter()
                time.sleep(max(0.0, wait))
    finally:
        bridge.close()
        scratch.cleanup()
    return {"steps": len(frames), "max_position_error_m": None if gui else worst}


def run_network(run: Path, info: dict) -> Path:
    """The network the run drove on (``run.json`` ``network``), verified; ``ValueError``
    (one line) if not.

    A network built into the run (the ring's, the highway's) must be listed in its
    manifest (:func:`hsc_cosim.storage.rundir.verify_run` has checked its size and SHA-256); a
    configuration's own network, outside the run, must still have the SHA-256 that
    ``run.json`` ``inputs`` recorded when the session read it.
    """
    name = info.get("network")
    if not isinstance(name, str) or not name:
        raise ValueError(
            f"{run}/run.json: names no network (a run of an earlier version): a "
            "replay needs the network the run drove on"
        )
    if not Path(name).is_absolute():
        if name not in (info.get("files") or {}):
            raise ValueError(f"{run}/run.json: its network {name} is not in its manifest")
        return run_file(run, name)
    path = Path(name)
    digest = (info.get("inputs") or {}).get(name)
    if digest is None:
        raise ValueError(f"{run}/run.json: no SHA-256 of its network {name} in its inputs")
    try:
        regular = stat.S_ISREG(path.stat().st_mode)
    except OSError:
        regular = False
    if not regular:
        raise ValueError(f"{name}: the network {run} drove on is missing (not a regular file)")
    if sha256(path) != digest:
        raise ValueError(
            f"{name}: not the network {run} drove on (changed since: its SHA-256 "
            "differs from run.json's inputs)"
        )
    return path
