"""Studies of people: a human study directory checked before a participant's drives go
into it, and a participant added to its plan (never a synthetic study's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from hsc_cosim.scenario.kinds import AnyScenario
from hsc_cosim.storage.atomic import write_json
from hsc_cosim.storage.rundir import clear
from hsc_cosim.studies.plan import (
    MANIFEST,
    STUDY_TREE,
    Session,
    StudyError,
    differences,
    make_plan,
    plan_sessions,
    read_plan,
    remove_derived,
)


def check_lab_directory(out: Path) -> None:
    """Refuse (:class:`StudyError`, one line) an ``experiment --out`` that is not a human
    study or a new directory: a synthetic study, a run, a validation directory, or one
    holding anything a study does not (a user's notes). Nothing is written."""
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise StudyError(f"{out}: exists and is not a directory")
    entries = [p for p in out.iterdir() if p.name != ".lock"]
    if not entries:
        return
    if not (out / MANIFEST).exists():
        raise StudyError(
            f"{out}: holds {entries[0].name!r} and is not a study; a human study "
            "needs a new directory (choose another --out)"
        )
    plan = read_plan(out)
    if plan["drivers"] != "live":
        raise StudyError(
            f"{out}: a synthetic study (hsc-cosim study); people's drives go "
            "into a human study of their own (choose another --out)"
        )
    try:
        clear(out, STUDY_TREE, True, "study", delete=False)  # anything a study does not hold
    except OSError as err:
        raise StudyError(str(err)) from None


def add_participant(
    out: Path,
    scn: AnyScenario,
    participant: int,
    conditions: Sequence[str],
    overrides: Sequence[str] = (),
) -> dict:
    """The human study of ``out`` with ``participant``'s sessions in it (it grows one
    participant at a time): created if new, else checked to be a human study of the same
    scenario and build (:class:`StudyError` naming the first difference) and extended.
    The study's analysis is removed: it no longer covers every participant."""
    from hsc_cosim.sumo.launch import sumo_path

    check_lab_directory(sumo_path(out))
    Path(out).mkdir(parents=True, exist_ok=True)
    mine = [Session(participant, c) for c in conditions]
    plan = make_plan(
        scn.model_copy(update={"participant": 1}),
        mine,  # each session sets its own
        overrides,
        drivers="live",
    )
    if (Path(out) / MANIFEST).exists():
        stored = read_plan(out)
        diff = [
            d
            for key in ("kind", "scenario", "versions")
            for d in differences(plan.get(key), stored.get(key), key)
        ]
        if diff:
            raise StudyError(
                f"{out}: another study ({diff[0].removeprefix('scenario.')}); use another --out"
            )
        known = {s.name for s in plan_sessions(stored)}
        stored["sessions"] += [asdict(s) for s in mine if s.name not in known]
        plan = stored
    write_json(plan, Path(out) / MANIFEST)
    remove_derived(out)
    return plan
