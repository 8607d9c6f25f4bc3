"""The few functions a script or a notebook needs, with the package's names.

Every path may be a ``str`` or a ``Path``. The command line does the same through these
modules (:mod:`hsc_cosim.cli`).
"""

from __future__ import annotations

import os
from pathlib import Path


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
    from hsc_cosim.plan import StudyError, read_plan

    if read_plan(Path(study_dir))["kind"] == "highway":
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
