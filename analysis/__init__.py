"""The analysis of studies from their files (never SUMO): tables, statistics, figures and
reports of the ring and the open roads, and the one dispatch on a study's kind."""

from __future__ import annotations

from pathlib import Path


def analyze(study: Path, recompute: bool = False, compare: Path | None = None) -> Path:
    """Analyse a study directory (its tables, figures and report) by its scenario's kind
    (the analysis's one dispatch on :data:`hsc_cosim.scenario.kinds.KINDS`); return the
    report's path. ``compare``: a second ring study to set beside it."""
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
                analyze(study / f"pop{seed}", recompute=recompute)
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
