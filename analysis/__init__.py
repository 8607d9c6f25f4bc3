"""Metrics, statistics and figures from exported run directories (never imports SUMO)."""

from __future__ import annotations

from pathlib import Path


def analyze(study: Path, recompute: bool = False, compare: Path | None = None) -> Path:
    """Analyse a study directory (its tables, figures and report) by its scenario's kind
    (the analysis's one dispatch on :data:`hsc_cosim.scenario.kinds.KINDS`); return the
    report's path. ``compare``: a second ring study to set beside it."""
    from hsc_cosim.scenario.kinds import KINDS
    from hsc_cosim.studies.plan import StudyError, read_plan

    if KINDS[read_plan(study)["kind"]].open_road:
        if compare is not None:
            raise StudyError("--compare: ring studies only")
        from hsc_cosim.analysis.highway_report import analyze_highway

        return analyze_highway(study, recompute=recompute)
    if compare is not None and KINDS[read_plan(compare)["kind"]].open_road:
        raise StudyError(f"--compare: {compare} is not a ring study")
    from hsc_cosim.analysis.report import analyze as analyze_ring

    return analyze_ring(study, recompute=recompute, compare=compare)
