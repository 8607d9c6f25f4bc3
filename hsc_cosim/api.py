"""The few functions a script or a notebook needs, with the package's names.

Every path may be a ``str`` or a ``Path``. ``settings`` are scenario keys as ``--set`` takes
them (dotted, e.g. ``{"traffic.tau_s": 1.2}``): :func:`run` and :func:`study` record them in
``run.json`` and ``study.json`` exactly as the command line records its flags. The command
line does the same through these modules (:mod:`hsc_cosim.cli`).

Examples
--------
>>> from hsc_cosim import api
>>> r = api.run("scenarios/ring.yaml", "haptic", "results/tau",
...             {"traffic.tau_s": 1.2})  # doctest: +SKIP
>>> r.metrics["platoon_speed_std_mps"]  # doctest: +SKIP
>>> api.study("scenarios/ring.yaml", "results/s", participants=4)  # doctest: +SKIP
>>> api.sessions("results/s").groupby("condition")["jam_dissipated"].mean()  # doctest: +SKIP
>>> api.study("my.sumocfg", "results/net", conditions=["automated"],
...           penetrations=[0, 0.05], grid={"controller.kind": ["follower_stopper",
...           "pi_saturation"]})  # doctest: +SKIP

A researcher's own libsumo or TraCI script attaches the equipped cars as a step
listener: :class:`hsc_cosim.listener.EquippedCars`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

    from hsc_cosim.config import AnyScenario
    from hsc_cosim.engine import RunResult


def scenario(
    path: str | os.PathLike, settings: Mapping[str, object] | None = None
) -> tuple[AnyScenario, list[str]]:
    """Load a scenario file with ``settings`` applied and checked as ``--set`` would be.

    Returns the scenario and the settings as ``KEY=VALUE`` strings (what ``run.json``
    ``overrides`` holds). Raises :class:`hsc_cosim.config.ScenarioError` (one line) for
    a key that does not exist or a value the scenario refuses.
    """
    from hsc_cosim.config import Override, load_scenario

    ovs = [Override(str(k), v, f"settings[{k!r}]") for k, v in (settings or {}).items()]
    return load_scenario(Path(path), *ovs), [str(ov) for ov in ovs]


def run(path: str | os.PathLike, condition: str | None = None,
        out: str | os.PathLike | None = None, settings: Mapping[str, object] | None = None,
        force: bool = False) -> RunResult:  # fmt: skip
    """Run one session (``hsc-cosim run``) of the scenario file (ring, highway or a
    ``.sumocfg``) with ``settings``.

    ``out`` defaults to ``results/<name>-<condition>-...`` as on the command line; an
    existing run there is refused unless ``force``. Returns where it was written, its
    ``run.json`` content and its metrics.
    """
    from hsc_cosim.config import OPEN_ROADS
    from hsc_cosim.runner import default_out_dir, run_session

    scn, overrides = scenario(path, settings)
    if scn.kind in OPEN_ROADS:  # the condition is a key of the scenario, as --condition sets
        if condition is not None:
            scn, overrides = scenario(path, {**(settings or {}), "condition": condition})
        from hsc_cosim.highway import open_road_out_dir, run_highway_session

        target = Path(out) if out is not None else open_road_out_dir(scn, overrides)
        return run_highway_session(scn, target, force=force, overrides=overrides)
    condition = condition or scn.condition
    target = Path(out) if out is not None else default_out_dir(scn, condition,
                                                               overrides=overrides)  # fmt: skip
    return run_session(scn, condition, target, force=force, overrides=overrides)


def study(path: str | os.PathLike, out: str | os.PathLike,
          settings: Mapping[str, object] | None = None, participants: int = 24,
          conditions: Iterable[str] = ("manual", "haptic", "automated"), workers: int = 2,
          resume: bool = False, force: bool = False,
          penetrations: Iterable[float] = (0.0, 0.02, 0.05, 0.1),
          traffic_seeds: Iterable[int] | None = None,
          grid: Mapping[str, Iterable[object]] | None = None) -> Path:  # fmt: skip
    """Run a study (``hsc-cosim study``) and its analysis; return the report's path.

    A ring scenario: ``participants`` x ``conditions``; an open road (highway, a
    ``.sumocfg``): ``penetrations`` x ``conditions`` x ``traffic_seeds`` (default: the
    scenario's seed). ``grid`` (scenario key -> values) runs every session once per
    combination (``--grid``). The sessions run in ``workers`` spawned processes, which
    import the calling script again: call this under ``if __name__ == "__main__":`` in
    a script (a notebook needs nothing). ``resume`` and ``force`` are the command line's
    ``--resume`` and ``--force``.
    """
    from hsc_cosim.config import OPEN_ROADS
    from hsc_cosim.files import locked
    from hsc_cosim.plan import check_grid, highway_sessions
    from hsc_cosim.study import run_study

    scn, overrides = scenario(path, settings)
    grid_values = {str(k): list(v) for k, v in (grid or {}).items()}
    check_grid(scn.model_dump(mode="json"), grid_values)  # as the sessions will run them
    todo = None
    if scn.kind in OPEN_ROADS:
        seeds = list(traffic_seeds) if traffic_seeds is not None else None
        todo = highway_sessions([float(p) for p in penetrations], tuple(conditions), None,
                                seeds)  # fmt: skip
    out = Path(out)
    with locked(out, "study"):
        run_study(scn, out, participants, tuple(conditions), workers, resume, force=force,
                  overrides=overrides, todo=todo, grid=grid_values)  # fmt: skip
    return analyze_study(out)


def sessions(study_dir: str | os.PathLike) -> pd.DataFrame:
    """Every session of a study, one row each: its settings (session, participant,
    condition, penetration, seed, its grid values, status and reason) and its metrics,
    verified on disk as the report reads them
    (:func:`hsc_cosim.analysis.report.collect_metrics`)."""
    from hsc_cosim.analysis.report import collect_metrics

    return collect_metrics(Path(study_dir))


def analyze_study(study_dir: str | os.PathLike, recompute: bool = False,
                  compare: str | os.PathLike | None = None) -> Path:  # fmt: skip
    """Rebuild a study's metrics, statistics, figures and report (``hsc-cosim analyze``).

    Parameters
    ----------
    study_dir : str or PathLike
        A study directory (with ``study.json``): ring or highway.
    recompute : bool
        Compute every session's metrics again from its files (else its ``metrics.json``).
    compare : str or PathLike, optional
        Another ring study whose participants the report puts beside these.

    Returns
    -------
    Path
        The Markdown report (``report.html`` beside it).

    Raises
    ------
    hsc_cosim.plan.StudyError
        ``study_dir`` is not a study, or ``compare`` is given where it cannot apply.

    Examples
    --------
    >>> analyze_study("results/study")  # doctest: +SKIP
    PosixPath('results/study/report.md')
    """
    from hsc_cosim.config import OPEN_ROADS
    from hsc_cosim.plan import StudyError, read_plan

    if read_plan(Path(study_dir))["kind"] in OPEN_ROADS:
        if compare is not None:
            raise StudyError("--compare: ring studies only")
        from hsc_cosim.analysis.highway_report import analyze_highway

        return analyze_highway(Path(study_dir), recompute=recompute)
    if compare is not None and read_plan(Path(compare))["kind"] != "ring":
        raise StudyError(f"--compare: {compare} is not a ring study")
    from hsc_cosim.analysis.report import analyze

    return analyze(study_dir, recompute=recompute,
                   compare=Path(compare) if compare is not None else None)  # fmt: skip


def run_metrics(run_dir: str | os.PathLike) -> dict:
    """The paper's metrics of a ring run (section IV), computed from its files.

    Parameters
    ----------
    run_dir : str or PathLike
        A run directory (``hsc-cosim run``, or a study's ``runs/NAME``).

    Returns
    -------
    dict
        The metrics as ``metrics.json`` holds them (``None`` where the data cannot give
        one, with ``warnings`` saying why).
    """
    from hsc_cosim.metrics import compute_metrics

    return compute_metrics(Path(run_dir))
