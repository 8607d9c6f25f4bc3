"""The analysis of studies from their files (never SUMO): tables, statistics, figures and
reports of the ring and the open roads, and the one dispatch on a study's kind."""

from __future__ import annotations

from pathlib import Path


def analyze(
    study: Path, recompute: bool = False, compare: Path | None = None, pdf: bool = False
) -> Path:
    """Analyse a study directory (its tables, figures and report) by its scenario's kind
    (the analysis's one dispatch on :data:`hsc_cosim.scenario.kinds.KINDS`); return the
    report's path. ``compare``: a second ring study to set beside it; ``pdf``: every
    figure also as PDF."""
    from hsc_cosim.analysis.stamp import remove_stamp, write_stamp
    from hsc_cosim.analysis.style import pdf_copies

    from hsc_cosim.storage.rundir import locked
    from hsc_cosim.studies.plan import read_plan, read_populations

    if read_populations(study) is None:
        read_plan(study)  # not a study: StudyError before any file is written
    with locked(study, "study"), pdf_copies(pdf):  # the stamp is the state it analysed
        remove_stamp(study)
        report = _analyze(study, recompute, compare)
        write_stamp(study, analysis_options(study, recompute, compare, pdf), report)
    return report


def analysis_options(study: Path, recompute: bool, compare: Path | None, pdf: bool) -> dict:
    """What an analysis ran with, as its stamp records it: whether its metrics are the
    current code's (recomputed, or its sessions ran this code), the PDFs, and the
    compared study with its own state."""
    from hsc_cosim.analysis.stamp import state_digest

    from hsc_cosim import source_digest
    from hsc_cosim.studies.plan import StudyError, read_plan, read_populations

    try:
        seeds = read_populations(study)
        plans = [read_plan(study / f"pop{s}") for s in seeds] if seeds else [read_plan(study)]
        ran = {p.get("versions", {}).get("source_digest") for p in plans}
    except (StudyError, OSError, ValueError):
        ran = set()  # the analysis says what is wrong
    current = recompute or ran == {source_digest()}
    other = None if compare is None else state_digest(compare, {})
    return {"current_metrics": current, "pdf": pdf, "compare": str(compare), "compared": other}


def current_report(
    study: Path, recompute: bool = False, compare: Path | None = None, pdf: bool = False
) -> Path | None:
    """The report of ``study`` if its analysis on disk is current (nothing changed since,
    :mod:`hsc_cosim.analysis.stamp`) for these options, else None."""
    from hsc_cosim.analysis.stamp import current

    return current(Path(study), analysis_options(Path(study), recompute, compare, pdf))


def _analyze(study: Path, recompute: bool, compare: Path | None) -> Path:
    from hsc_cosim.scenario.kinds import KINDS
    from hsc_cosim.studies.plan import StudyError, read_plan, read_populations

    seeds = read_populations(study)
    if recompute:  # before anything is removed
        for each in [study / f"pop{seed}" for seed in seeds] if seeds is not None else [study]:
            _recomputable(each)
    if seeds is not None:  # a study per population, then pooled
        if compare is not None:
            raise StudyError("--compare: a single study, not a --population-seeds validation")
        from hsc_cosim.analysis.pooled import analyze_populations, remove_pooled

        from hsc_cosim.storage.rundir import locked

        with locked(study, "validation"):
            remove_pooled(study)  # a population that fails leaves no old pooling
            for seed in seeds:
                _analyze(study / f"pop{seed}", recompute, None)
            return analyze_populations(study, seeds)
    if KINDS[read_plan(study)["kind"]].open_road:
        if compare is not None:
            raise StudyError("--compare: ring studies only")
        from hsc_cosim.analysis.open_road_report import analyze_open_road

        return analyze_open_road(study, recompute=recompute)
    if compare is not None and KINDS[read_plan(compare)["kind"]].open_road:
        raise StudyError(f"--compare: {compare} is not a ring study")
    from hsc_cosim.analysis.report import analyze_ring

    return analyze_ring(study, recompute=recompute, compare=compare)


def _recomputable(study: Path) -> None:
    """Refuse (one line) to recompute the metrics of a study whose sessions kept their
    metrics only (``output.keep: metrics``): there are no trajectories to compute from.
    A study that cannot be read is left to the analysis, which says so."""
    from hsc_cosim.storage.rundir import NotKeptError
    from hsc_cosim.studies.plan import StudyError, read_plan

    try:
        plan = read_plan(study)
    except StudyError:
        return
    if (plan["scenario"].get("output") or {}).get("keep") == "metrics":
        raise NotKeptError(
            f"{study}: has no trajectories to recompute its metrics from: its sessions kept "
            "their metrics and run.json only (output.keep: metrics); hsc-cosim study "
            "--resume rewrites its report from their metrics.json"
        )
