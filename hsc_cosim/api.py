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

import dataclasses
import os
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.conditions import PAPER_CONDITIONS

if TYPE_CHECKING:
    import pandas as pd

    from hsc_cosim.lab.setup import PedalOptions, ViewOptions
    from hsc_cosim.scenario.kinds import AnyScenario
    from hsc_cosim.scenario.load import Settings
    from hsc_cosim.session.record import RunResult
    from hsc_cosim.studies.request import StudyRequest


def _path(value: object, name: str) -> Path:
    """``value`` as a path, or a one-line :class:`~hsc_cosim.scenario.schema.ScenarioError`."""
    from hsc_cosim.scenario.schema import ScenarioError

    if not isinstance(value, str | os.PathLike) or isinstance(value, bytes):
        raise ScenarioError(f"{name}: a path (str or os.PathLike), not {type(value).__name__}")
    return Path(value)


def scenario(
    path: str | os.PathLike, settings: Settings | None = None, **keys: object
) -> tuple[AnyScenario, list[str]]:
    """Load a scenario file with ``settings`` (then ``keys``) applied and checked as
    ``--set`` would be.

    Returns the scenario and the settings as ``KEY=VALUE`` strings (what ``run.json``
    ``overrides`` holds). Raises :class:`hsc_cosim.scenario.schema.ScenarioError` (one line) for
    a key that does not exist, a value the scenario refuses or an argument of another
    type; every function here raises it (or :class:`hsc_cosim.studies.plan.StudyError`, one of
    its kind) for an input it cannot use.
    """
    from hsc_cosim.scenario.load import load_scenario, settings_overrides

    path = _path(path, "path")
    ovs = settings_overrides(settings, **keys)
    return load_scenario(path, *ovs), [str(ov) for ov in ovs]


def run(
    path: str | os.PathLike,
    condition: str | None = None,
    out: str | os.PathLike | None = None,
    settings: Settings | None = None,
    force: bool = False,
    *,
    pedal_trace: str | os.PathLike | None = None,
    fmt: str = "parquet",
    progress: Callable[[float, float], None] | None = None,
    law: object | None = None,
) -> RunResult:
    """Run one session (``hsc-cosim run``) of the scenario file (ring, highway or a
    ``.sumocfg``) with ``settings``.

    ``out`` defaults to ``results/<name>-<condition>-...`` as on the command line; an
    existing run there is refused unless ``force``. ``pedal_trace``: a CSV of
    ``t_s,accelerator,brake`` replacing the ring participant's foot (with ``automated``
    the automation drives until the trace presses a pedal beyond 5 %, then the trace
    drives). ``fmt``: ``parquet`` or ``csv``; ``progress(t_s, end_s)`` as
    the session advances. ``law``: a target-speed law's class (built with
    ``controller.params``) or instance (used as it is) becomes the controller
    (:mod:`hsc_cosim.models.plugins`). Returns where it was written, its ``run.json``
    content and its metrics. Every argument is checked before the session starts
    (:class:`hsc_cosim.scenario.schema.ScenarioError`,
    :class:`hsc_cosim.models.plugins.PluginError`).
    """
    from hsc_cosim import session
    from hsc_cosim.models.plugins import check_scenario, given
    from hsc_cosim.scenario.load import with_law

    if law is not None:
        with given(law) as name:
            return run(
                path,
                condition,
                out,
                with_law(settings, name),
                force,
                pedal_trace=pedal_trace,
                fmt=fmt,
                progress=progress,
            )
    from hsc_cosim.scenario.conditions import CONDITIONS
    from hsc_cosim.scenario.kinds import KINDS
    from hsc_cosim.scenario.schema import ScenarioError
    from hsc_cosim.session.naming import default_out_dir
    from hsc_cosim.studies.request import flag

    if condition is not None and (not isinstance(condition, str) or condition not in CONDITIONS):
        raise ScenarioError(f"condition: one of {', '.join(CONDITIONS)}, not {condition!r}")
    target = _path(out, "out") if out is not None else None
    trace = _path(pedal_trace, "pedal_trace") if pedal_trace is not None else None
    force = flag(force, "force")
    scn, overrides = scenario(path, settings)
    check_scenario(scn)
    source = None
    if KINDS[scn.kind].open_road:  # the condition is a key of the scenario, as --condition sets
        if trace is not None:
            raise ScenarioError("pedal_trace: does not apply to an open road")
        if condition is not None:
            scn, overrides = scenario(path, settings, condition=condition)
        condition = None
    else:
        condition = condition or scn.condition
        source = _trace_pedals(scn, condition, trace) if trace is not None else None
    if target is None:
        target = default_out_dir(scn, condition, trace, overrides)
    return session.run(
        scn,
        target,
        condition=condition,
        force=force,
        overrides=overrides,
        pedal_input=source,
        fmt=fmt,
        progress=progress,
    )


def _trace_pedals(scn: AnyScenario, condition: str, trace: Path):
    """The pedal trace ``trace`` as the ring ego's input, checked to cover the session
    (:class:`~hsc_cosim.scenario.schema.ScenarioError` if not)."""
    from hsc_cosim.models.pedal_sources import Supervised, TracePedals
    from hsc_cosim.scenario.conditions import CONDITIONS
    from hsc_cosim.scenario.schema import ScenarioError

    if not CONDITIONS[condition].participant:
        raise ScenarioError(f"pedal_trace: needs a co-simulated condition, not {condition}")
    source = TracePedals.from_csv(trace)
    if source.end_s < scn.duration_s:
        lasts = f"the session lasts {scn.duration_s:g} s (--duration shortens it)"
        raise ScenarioError(f"pedal_trace: {trace} ends at {source.end_s:g} s, {lasts}")
    if source.start_s > scn.step_length_s:
        raise ScenarioError(
            f"pedal_trace: {trace} starts at {source.start_s:g} s, "
            f"after the session's first step ({scn.step_length_s:g} s)"
        )
    if source.ignored_columns:
        ignored = ", ".join(source.ignored_columns)
        warnings.warn(f"pedal_trace: ignoring column(s) {ignored}", stacklevel=3)
    return Supervised(source) if CONDITIONS[condition].automated else source


def study(
    path: str | os.PathLike,
    out: str | os.PathLike,
    settings: Settings | None = None,
    *,
    participants: int = 24,
    conditions: Iterable[str] = PAPER_CONDITIONS,
    workers: int = 2,
    resume: bool = False,
    force: bool = False,
    penetrations: Iterable[float] | None = None,
    controllers: Iterable[str] | None = None,
    traffic_seeds: Iterable[int] | None = None,
    grid: Mapping[str, Iterable[object]] | None = None,
    population_seeds: Iterable[int] | None = None,
    scheduler: str | None = None,
    progress: Callable[[dict], None] | None = None,
    law: type | None = None,
) -> Path:
    """Run a study (``hsc-cosim study``) and its analysis; return the report's path.

    A ring scenario: ``participants`` x ``conditions``, or one such study per
    ``population_seeds`` (each into ``out/pop<seed>/``, then pooled); an open road
    (highway, a ``.sumocfg``): ``penetrations`` (default
    :data:`hsc_cosim.scenario.open_road.OPEN_ROAD_RATES`) x ``conditions`` x
    ``controllers`` x ``traffic_seeds`` (defaults: the scenario's). ``grid`` (scenario key
    -> values) runs every session once per combination (``--grid``). The sessions run in
    ``workers`` spawned processes (or on the Dask ``scheduler``), which import the calling
    script again: call this under ``if __name__ == "__main__":`` in a script (a notebook
    needs nothing; a script without it is refused, naming the line). ``progress`` is
    called with every finished session's row. ``law``: a target-speed law's class,
    which the workers import by its module path, becomes the controller.

    Every argument is checked before anything is written
    (:class:`hsc_cosim.studies.plan.StudyError`, one line naming it). Sessions that fail
    do not stop the others; once the report is written they raise
    :class:`hsc_cosim.studies.run.StudyFailed` (``resume=True`` runs them again).
    """
    from hsc_cosim.models.plugins import importable
    from hsc_cosim.scenario.load import with_law
    from hsc_cosim.studies.run import refuse_unguarded_main

    refuse_unguarded_main("api.study")
    if law is not None:
        settings = with_law(settings, importable(law))
    return execute_study(
        prepare_study(
            path,
            out,
            settings,
            participants=participants,
            conditions=conditions,
            workers=workers,
            resume=resume,
            force=force,
            penetrations=penetrations,
            controllers=controllers,
            traffic_seeds=traffic_seeds,
            grid=grid,
            population_seeds=population_seeds,
            scheduler=scheduler,
        ),
        progress,
    )


def prepare_study(
    path: str | os.PathLike, out: str | os.PathLike, settings=None, **arguments: object
) -> StudyRequest:
    """:func:`study`'s arguments checked, its scenario loaded and its sessions planned
    (nothing written); :func:`study` runs what this returns."""
    from hsc_cosim.models.plugins import check_scenario
    from hsc_cosim.studies.request import study_request
    from hsc_cosim.studies.run import plan_study

    out = _path(out, "out")
    scn, overrides = scenario(path, settings)
    check_scenario(scn)
    req = study_request(scn, out, overrides=overrides, **arguments)
    planned, _ = plan_study(
        scn,
        participants=req.participants,
        conditions=req.conditions,
        todo=req.todo,
        overrides=req.overrides,
        grid=req.grid,
    )  # as study.json will be checked, before any file
    return dataclasses.replace(req, n_sessions=len(planned))


def execute_study(
    req: StudyRequest,
    progress: Callable[[dict], None] | None = None,
    started: dict | None = None,
) -> Path:
    """Run a study :func:`prepare_study` checked, and its analysis (a lock held from the
    sessions to the report); ``started``: how it was started, for ``provenance.json``
    (:func:`hsc_cosim.studies.run.invocation`). Returns the report's path or raises
    :class:`hsc_cosim.studies.run.StudyFailed` as :func:`study` does."""
    from hsc_cosim.analysis import analyze
    from hsc_cosim.storage.rundir import locked
    from hsc_cosim.studies.plan import complete_sessions
    from hsc_cosim.studies.run import StudyFailed, run_populations, run_study

    runs = dict(
        participants=req.participants,
        conditions=req.conditions,
        workers=req.workers,
        resume=req.resume,
        force=req.force,
        overrides=req.overrides,
        progress=progress,
        started=started,
    )
    if req.population_seeds is not None:
        from hsc_cosim.analysis.pooled import analyze_populations

        with locked(req.out, "validation"):
            run_populations(req.scn, req.out, seeds=req.population_seeds, **runs)
            for seed in req.population_seeds:
                analyze(req.out / f"pop{seed}")
            report = analyze_populations(req.out, req.population_seeds)
        dirs = [req.out / f"pop{seed}" for seed in req.population_seeds]
    else:
        with locked(req.out, "study"):
            run_study(
                req.scn, req.out, scheduler=req.scheduler, todo=req.todo, grid=req.grid, **runs
            )
            report = analyze(req.out)
        dirs = [req.out]
    counts = [complete_sessions(d) for d in dirs]
    done, total = sum(c[0] for c in counts), sum(c[1] for c in counts)
    if done < total:
        where = req.out / ("pop*" if req.population_seeds is not None else "")
        raise StudyFailed(report, done, total, where)
    return report


def sessions(study_dir: str | os.PathLike) -> pd.DataFrame:
    """Every session of a study, one row each: its settings (session, participant,
    condition, penetration, seed, its grid values, status and reason) and its metrics,
    verified on disk as the report reads them
    (:func:`hsc_cosim.analysis.report.collect_metrics`)."""
    from hsc_cosim.analysis.report import collect_metrics

    return collect_metrics(Path(study_dir))


def analyze_study(
    study_dir: str | os.PathLike,
    recompute: bool = False,
    compare: str | os.PathLike | None = None,
    pdf: bool = False,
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
    pdf : bool
        Every figure also as a vector PDF beside its PNG.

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

    other = Path(compare) if compare is not None else None
    return analyze(Path(study_dir), recompute=recompute, compare=other, pdf=pdf)


def current_analysis(
    study_dir: str | os.PathLike,
    recompute: bool = False,
    compare: str | os.PathLike | None = None,
    pdf: bool = False,
) -> Path | None:
    """The report of a study whose analysis on disk is current for these options (nothing
    in the study, the code or the options changed since, ``analysis.json``), else None.

    Examples
    --------
    >>> current_analysis("results/study") or analyze_study("results/study")  # doctest: +SKIP
    PosixPath('results/study/report.md')
    """
    from hsc_cosim.analysis import current_report

    other = Path(compare) if compare is not None else None
    return current_report(Path(study_dir), recompute=recompute, compare=other, pdf=pdf)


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


def live(
    path: str | os.PathLike,
    condition: str,
    out: str | os.PathLike | None = None,
    settings: Settings | None = None,
    *,
    pedal: PedalOptions | None = None,
    view: ViewOptions | None = None,
    fmt: str = "parquet",
    force: bool = False,
) -> RunResult:
    """Drive one ring session on a live pedal, paced to wall-clock time (``hsc-cosim
    live``); returns it as :func:`run` does (``run_info["ended_by"]`` says how it
    ended: ``pedal_lost`` when the pedal was gone too long, never analysed).

    Waits for the pedal's first reading (:class:`hsc_cosim.lab.setup.NoPedal` if none
    comes); Ctrl-C or SIGTERM ends the drive with everything written.
    """
    from hsc_cosim.lab.setup import LiveSetup, PedalOptions, ViewOptions, failure_warning
    from hsc_cosim.models.chain import warm_up
    from hsc_cosim.models.plugins import check_scenario
    from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
    from hsc_cosim.scenario.schema import ScenarioError
    from hsc_cosim.session.naming import default_out_dir
    from hsc_cosim.storage.rundir import RUN_TREE, clear
    from hsc_cosim.studies.request import flag

    if condition not in PAPER_CONDITIONS:
        raise ScenarioError(f"condition: one of {', '.join(PAPER_CONDITIONS)}, not {condition!r}")
    scn, overrides = scenario(path, settings)
    if scn.kind != "ring":
        raise ScenarioError(f"{path}: live sessions run on the ring")
    check_scenario(scn)  # a plugin law is refused before the pedal is opened
    target = _path(out, "out") if out is not None else None
    target = target or default_out_dir(scn, condition, overrides=overrides, live=True)
    clear(target, RUN_TREE, flag(force, "force"), "run", delete=False)  # before the pedal
    setup = LiveSetup(pedal or PedalOptions(), view or ViewOptions())
    if (text := failure_warning(scn, (condition,))) is not None:
        warnings.warn(text, stacklevel=2)
    try:
        warm_up(scn)  # the chain's kernel is compiled before the clock starts
        return setup.drive(
            scn, condition, target, condition, fmt=fmt, force=force, overrides=overrides
        )
    finally:
        setup.close()


def experiment(
    path: str | os.PathLike,
    out: str | os.PathLike,
    participant: int,
    settings: Settings | None = None,
    *,
    order: str = "latin",
    practice_s: float = 120.0,
    pedal: PedalOptions | None = None,
    view: ViewOptions | None = None,
    confirm: Callable[[str], object] = input,
    ask_line: Callable[[str], str] = input,
    on_drive: Callable[[RunResult], None] | None = None,
    started: dict | None = None,
) -> str:
    """One participant through the paper's protocol into the human study ``out``
    (``hsc-cosim experiment``): a manual practice drive of ``practice_s``, the three
    conditions in ``order`` (``latin``: a balanced Latin square by participant,
    ``random`` or ``M,H,A``), each followed by its questionnaire.

    Resumes where the participant stopped (a drive whose pedal was lost is driven
    again, never counted). ``confirm`` waits for the operator before each drive,
    ``ask_line`` reads the answers, ``on_drive`` sees every drive's result. Returns
    ``complete``, ``input_ended``, ``interrupted`` or raises
    :class:`hsc_cosim.lab.setup.NoPedal`.
    """
    from hsc_cosim.lab import experiment as xp
    from hsc_cosim.lab.setup import LiveSetup, PedalOptions, ViewOptions, failure_warning
    from hsc_cosim.models.plugins import check_scenario
    from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
    from hsc_cosim.scenario.schema import MAX_PARTICIPANTS, ScenarioError
    from hsc_cosim.studies.human import check_lab_directory

    out = _path(out, "out")
    scn, overrides = scenario(path, settings)
    if scn.kind != "ring":
        raise ScenarioError(f"{path}: experiments run on the ring")
    check_scenario(scn)
    if not isinstance(participant, int) or not 1 <= participant <= MAX_PARTICIPANTS:
        raise ScenarioError(f"participant: must lie in 1-{MAX_PARTICIPANTS}")
    if not 1 <= practice_s <= 3600:
        raise ScenarioError("practice_s: must lie in [1, 3600] s")
    try:
        chosen = xp.participant_order(participant, order, scn.population.seed)
        xp.read_protocol(out)
    except xp.ProtocolError as err:
        raise ScenarioError(str(err)) from None
    check_lab_directory(out)  # nothing is written into a directory that is not ours
    setup = LiveSetup(pedal or PedalOptions(), view or ViewOptions())  # refused before a file
    if (text := failure_warning(scn, PAPER_CONDITIONS)) is not None:
        warnings.warn(text, stacklevel=2)
    try:
        return xp.run_participant(
            out,
            scn,
            participant,
            overrides=overrides,
            order=(order, chosen),
            practice_s=practice_s,
            setup=setup,
            confirm=confirm,
            ask_line=ask_line,
            on_drive=on_drive,
            started=started,
        )
    finally:
        setup.close()
