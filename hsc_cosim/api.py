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
listener: :class:`hsc_cosim.session.listener.EquippedCars`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.conditions import PAPER_CONDITIONS

if TYPE_CHECKING:
    import pandas as pd

    from hsc_cosim.scenario.schema import AnyScenario
    from hsc_cosim.session.record import RunResult


def _path(value: object, name: str) -> Path:
    """``value`` as a path, or a one-line :class:`~hsc_cosim.scenario.schema.ScenarioError`."""
    from hsc_cosim.scenario.schema import ScenarioError

    if not isinstance(value, str | os.PathLike) or isinstance(value, bytes):
        raise ScenarioError(f"{name}: a path (str or os.PathLike), not {type(value).__name__}")
    return Path(value)


def _items(
    value: object, name: str, kind: type | tuple[type, ...], what: str, bools: bool = False
) -> list:
    """An iterable argument as a list of ``kind`` (never a string taken letter by
    letter, never a bool for a number), or a one-line
    :class:`~hsc_cosim.scenario.schema.ScenarioError` naming ``name``."""
    from hsc_cosim.scenario.schema import ScenarioError

    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
        raise ScenarioError(
            f"{name}: a list of {what}, not {type(value).__name__} {str(value)[:40]!r}"
        )
    items = list(value)
    bad = next(
        (x for x in items if not isinstance(x, kind) or (isinstance(x, bool) and not bools)), None
    )
    if bad is not None or not items:
        got = "nothing" if not items else f"{type(bad).__name__} {bad!r}"
        raise ScenarioError(f"{name}: a list of {what}, without repeats; got {got}")
    return items


def _flag(value: object, name: str) -> bool:
    from hsc_cosim.scenario.schema import ScenarioError

    if not isinstance(value, bool):
        raise ScenarioError(f"{name}: True or False, not {value!r}")
    return value


def scenario(
    path: str | os.PathLike, settings: Mapping[str, object] | None = None
) -> tuple[AnyScenario, list[str]]:
    """Load a scenario file with ``settings`` applied and checked as ``--set`` would be.

    Returns the scenario and the settings as ``KEY=VALUE`` strings (what ``run.json``
    ``overrides`` holds). Raises :class:`hsc_cosim.scenario.schema.ScenarioError` (one line) for
    a key that does not exist, a value the scenario refuses or an argument of another
    type; every function here raises it (or :class:`hsc_cosim.studies.plan.StudyError`, one of
    its kind) for an input it cannot use.
    """
    from hsc_cosim.scenario.load import Override, load_scenario
    from hsc_cosim.scenario.schema import ScenarioError

    path = _path(path, "path")
    if settings is not None and not isinstance(settings, Mapping):
        raise ScenarioError(
            "settings: a mapping of scenario keys to values, e.g. "
            f"{{'traffic.tau_s': 1.2}}, not {type(settings).__name__}"
        )
    bad = next((k for k in settings or {} if not isinstance(k, str)), None)
    if bad is not None:
        raise ScenarioError(f"settings: the keys are dotted names, not {bad!r}")
    ovs = [Override(k, v, f"settings[{k!r}]") for k, v in (settings or {}).items()]
    return load_scenario(path, *ovs), [str(ov) for ov in ovs]


def run(
    path: str | os.PathLike,
    condition: str | None = None,
    out: str | os.PathLike | None = None,
    settings: Mapping[str, object] | None = None,
    force: bool = False,
) -> RunResult:
    """Run one session (``hsc-cosim run``) of the scenario file (ring, highway or a
    ``.sumocfg``) with ``settings``.

    ``out`` defaults to ``results/<name>-<condition>-...`` as on the command line; an
    existing run there is refused unless ``force``. Returns where it was written, its
    ``run.json`` content and its metrics. Every argument is checked before the session
    starts (:class:`hsc_cosim.scenario.schema.ScenarioError`).
    """
    from hsc_cosim import session
    from hsc_cosim.scenario.conditions import CONDITIONS
    from hsc_cosim.scenario.kinds import KINDS
    from hsc_cosim.scenario.schema import ScenarioError
    from hsc_cosim.session.naming import default_out_dir

    if condition is not None and (not isinstance(condition, str) or condition not in CONDITIONS):
        raise ScenarioError(f"condition: one of {', '.join(CONDITIONS)}, not {condition!r}")
    target = _path(out, "out") if out is not None else None
    force = _flag(force, "force")
    scn, overrides = scenario(path, settings)
    if KINDS[scn.kind].open_road:  # the condition is a key of the scenario, as --condition sets
        if condition is not None:
            scn, overrides = scenario(path, {**(settings or {}), "condition": condition})
        condition = None
    else:
        condition = condition or scn.condition
    if target is None:
        target = default_out_dir(scn, condition, overrides=overrides)
    return session.run(scn, target, condition=condition, force=force, overrides=overrides)


OPEN_ROAD_RATES = (0.0, 0.02, 0.05, 0.1)
""":func:`study`'s default shares of equipped cars (open roads)."""


def study(
    path: str | os.PathLike,
    out: str | os.PathLike,
    settings: Mapping[str, object] | None = None,
    participants: int = 24,
    conditions: Iterable[str] = PAPER_CONDITIONS,
    workers: int = 2,
    resume: bool = False,
    force: bool = False,
    penetrations: Iterable[float] = OPEN_ROAD_RATES,
    traffic_seeds: Iterable[int] | None = None,
    grid: Mapping[str, Iterable[object]] | None = None,
) -> Path:
    """Run a study (``hsc-cosim study``) and its analysis; return the report's path.

    A ring scenario: ``participants`` x ``conditions``; an open road (highway, a
    ``.sumocfg``): ``penetrations`` x ``conditions`` x ``traffic_seeds`` (default: the
    scenario's seed). ``grid`` (scenario key -> values) runs every session once per
    combination (``--grid``). The sessions run in ``workers`` spawned processes, which
    import the calling script again: call this under ``if __name__ == "__main__":`` in
    a script (a notebook needs nothing; a script without it is refused, naming the
    line). ``resume`` and ``force`` are the command line's ``--resume`` and ``--force``.

    Every argument is checked before anything is written
    (:class:`hsc_cosim.scenario.schema.ScenarioError`, one line naming it). Sessions that fail
    do not stop the others; once the report is written they raise
    :class:`hsc_cosim.studies.run.StudyFailed` (``resume=True`` runs them again).
    """
    from hsc_cosim.scenario.conditions import CONDITIONS
    from hsc_cosim.scenario.kinds import OPEN_ROADS
    from hsc_cosim.scenario.schema import MAX_PARTICIPANTS, MAX_SEED
    from hsc_cosim.storage.rundir import locked
    from hsc_cosim.studies.plan import (
        StudyError,
        check_grid,
        complete_sessions,
        highway_sessions,
    )
    from hsc_cosim.studies.run import StudyFailed, plan_study, refuse_unguarded_main, run_study

    refuse_unguarded_main("api.study")
    out = _path(out, "out")
    resume, force = _flag(resume, "resume"), _flag(force, "force")
    if resume and force:
        raise StudyError("resume and force: choose one")
    for name, value, hi in (
        ("participants", participants, MAX_PARTICIPANTS),
        ("workers", workers, 256),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= hi:
            raise StudyError(f"{name}: an int in 1-{hi}, not {value!r}")
    conds = _items(conditions, "conditions", str, f"conditions ({', '.join(CONDITIONS)})")
    if not set(conds) <= set(CONDITIONS) or len(set(conds)) < len(conds):
        raise StudyError(
            f"conditions: a list of {', '.join(CONDITIONS)} without repeats, not {conds!r}"
        )
    if grid is not None and not isinstance(grid, Mapping):
        raise StudyError(
            f"grid: a mapping of scenario keys to lists of values, not {type(grid).__name__}"
        )
    grid_values = {}
    for key, values in (grid or {}).items():
        if not isinstance(key, str):
            raise StudyError(f"grid: the keys are dotted scenario keys, not {key!r}")
        grid_values[key] = _items(
            values,
            f"grid[{key!r}]",
            (str, int, float),
            "values (str, int, float or bool)",
            bools=True,
        )
    scn, overrides = scenario(path, settings)
    todo = None
    if scn.kind in OPEN_ROADS:
        shares = _items(penetrations, "penetrations", (int, float), "shares in [0, 1]")
        rates = [float(p) + 0.0 for p in shares]  # + 0.0: -0 is 0
        if not all(0 <= p <= 1 for p in rates) or len(set(rates)) < len(rates):
            raise StudyError(
                f"penetrations: distinct shares of equipped cars in [0, 1], not {rates!r}"
            )
        seeds = None
        if traffic_seeds is not None:
            seeds = _items(traffic_seeds, "traffic_seeds", int, f"seeds in 0-{MAX_SEED}")
            if not all(0 <= x <= MAX_SEED for x in seeds) or len(set(seeds)) < len(seeds):
                raise StudyError(
                    f"traffic_seeds: distinct seeds in 0-{MAX_SEED}, not {seeds[:10]!r}"
                )
        todo = highway_sessions(rates, tuple(conds), None, seeds)
    elif traffic_seeds is not None or penetrations is not OPEN_ROAD_RATES:
        raise StudyError(
            "penetrations, traffic_seeds: apply to open roads (highway, sumocfg), "
            f"not to the {scn.kind} scenario {path}"
        )
    varied = {"seed": "traffic_seeds"} if traffic_seeds is not None else {}
    check_grid(scn.model_dump(mode="json"), grid_values, varied)  # as the sessions run them
    plan_study(scn, participants, tuple(conds), todo, overrides, grid_values)  # no file yet
    with locked(out, "study"):
        run_study(
            scn,
            out,
            participants,
            tuple(conds),
            workers,
            resume,
            force=force,
            overrides=overrides,
            todo=todo,
            grid=grid_values,
        )
        report = analyze_study(out)
    done, total = complete_sessions(out)
    if done < total:
        raise StudyFailed(
            f"{out}: {total - done} of {total} sessions failed (each one's reason "
            f"in {out / 'sessions.csv'}; report {report}); resume=True runs them "
            "again"
        )
    return report


def sessions(study_dir: str | os.PathLike) -> pd.DataFrame:
    """Every session of a study, one row each: its settings (session, participant,
    condition, penetration, seed, its grid values, status and reason) and its metrics,
    verified on disk as the report reads them
    (:func:`hsc_cosim.analysis.report.collect_metrics`)."""
    from hsc_cosim.analysis.report import collect_metrics

    return collect_metrics(Path(study_dir))


def analyze_study(
    study_dir: str | os.PathLike, recompute: bool = False, compare: str | os.PathLike | None = None
) -> Path:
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
    hsc_cosim.studies.plan.StudyError
        ``study_dir`` is not a study, or ``compare`` is given where it cannot apply.

    Examples
    --------
    >>> analyze_study("results/study")  # doctest: +SKIP
    PosixPath('results/study/report.md')
    """
    from hsc_cosim.analysis import analyze

    return analyze(
        Path(study_dir), recompute=recompute, compare=Path(compare) if compare is not None else None
    )


def run_metrics(run_dir: str | os.PathLike) -> dict:
    """The metrics of a run, computed from its files: the paper's (section IV) for a ring
    run, :mod:`hsc_cosim.metrics.open_road`' for an open road (highway, a ``.sumocfg``).

    Parameters
    ----------
    run_dir : str or PathLike
        A run directory (``hsc-cosim run``, or a study's ``runs/NAME``).

    Returns
    -------
    dict
        The metrics as ``metrics.json`` holds them (``None`` where the data cannot give
        one, with ``warnings`` saying why).

    Raises
    ------
    hsc_cosim.scenario.schema.ScenarioError
        ``run_dir`` is not a run directory (no readable ``run.json``).
    """
    from hsc_cosim.metrics import run_metrics as metrics_of
    from hsc_cosim.scenario.schema import ScenarioError
    from hsc_cosim.storage.atomic import read_json

    run_dir = _path(run_dir, "run_dir")
    try:
        info = read_json(run_dir / "run.json")
    except (OSError, ValueError) as err:
        raise ScenarioError(f"{run_dir}: not a run directory ({err})") from None
    return metrics_of(run_dir, info)
