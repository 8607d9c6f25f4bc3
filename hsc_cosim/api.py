"""The few functions a script or a notebook needs, with the package's names.

Every path may be a ``str`` or a ``Path``. The command line does the same through these
modules (:mod:`hsc_cosim.cli`).
"""

from __future__ import annotations

import os
from pathlib import Path


def analyze_study(study_dir: str | os.PathLike, recompute: bool = False) -> Path:
    """Rebuild a study's metrics, statistics, figures and report (``hsc-cosim analyze``).

    Parameters
    ----------
    study_dir : str or PathLike
        A study directory (with ``study.json``): ring or highway.
    recompute : bool
        Compute every session's metrics again from its files (else its ``metrics.json``).

    Returns
    -------
    Path
        The Markdown report (``report.html`` beside it).

    Examples
    --------
    >>> analyze_study("results/study")  # doctest: +SKIP
    PosixPath('results/study/report.md')
    """
    from hsc_cosim.plan import read_plan

    if read_plan(Path(study_dir))["kind"] == "highway":
        from hsc_cosim.analysis.highway_report import analyze_highway

        return analyze_highway(Path(study_dir), recompute=recompute)
    from hsc_cosim.analysis.report import analyze

    return analyze(study_dir, recompute=recompute)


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
