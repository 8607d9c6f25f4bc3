"""The paper's protocol with a participant (section III): practice, three conditions in a
counterbalanced order, the silent failure, the acceptance questionnaire.

One participant at a time, into a study directory with the synthetic studies' layout
(``study.json``, ``runs/<participant>-<condition>/``), so ``hsc-cosim analyze`` works on
it unchanged; the practice drive goes to ``runs/<participant>-practice/`` (outside the
study's sessions: never analysed), the orders to ``protocol.json`` and the answers to
``acceptance.csv`` (:mod:`hsc_cosim.lab.questionnaire`).

A step is done when its record is: a session whose run directory verifies and is the
study's (:func:`hsc_cosim.studies.plan.check_session`), a practice drive that verifies, an
answered questionnaire. Running the protocol again for a participant skips the steps
done, so a crash or a Ctrl-C resumes with the first step not done.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hsc_cosim.lab import questionnaire as acceptance
from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.storage.atomic import read_json, write_json
from hsc_cosim.storage.rundir import verify_run

LETTERS = {c[0].upper(): c for c in PAPER_CONDITIONS}  # M, H, A
PROTOCOL = "protocol.json"
PRACTICE = "practice"
PRACTICE_CONDITION = "manual"  # the practice drive: a passive pedal, nothing automated


class ProtocolError(ValueError):
    """A protocol that cannot be run as asked; the message is one line."""


def latin_square(conditions: Sequence[str] = PAPER_CONDITIONS) -> list[tuple[str, ...]]:
    """A balanced Latin square (Williams 1949) of the conditions' orders.

    For ``n`` conditions, rows ``r`` of ``(r, r + 1, r - 1, r + 2, r - 2, ...) mod n``;
    with an odd ``n`` the square and its mirror (``2 n`` orders). Over a full set of
    rows each condition comes at each position equally often, and each condition
    follows each other one equally often (first-order carry-over balanced).
    """
    n = len(conditions)
    offsets = [0] + [(k + 1) // 2 * (1 if k % 2 else -1) for k in range(1, n)]
    rows = [tuple(conditions[(r + o) % n] for o in offsets) for r in range(n)]
    if n % 2:
        rows += [tuple(reversed(row)) for row in rows]
    return rows


def parse_order(text: str) -> tuple[str, ...]:
    """``M,H,A`` or ``manual,haptic,automated`` (each condition once)."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    order = tuple(LETTERS.get(p.upper(), p.lower()) for p in parts)
    if sorted(order) != sorted(PAPER_CONDITIONS):
        raise ProtocolError(
            f"--order: latin, random, or the three conditions once each (M,H,A), not {text!r}"
        )
    return order


def participant_order(participant: int, how: str, seed: int) -> tuple[str, ...]:
    """The order of participant ``participant``: ``latin`` (row ``(k - 1) mod 6`` of
    :func:`latin_square`), ``random`` (a permutation drawn from ``(seed, k)``, the same
    every time) or an explicit order."""
    if how == "latin":
        rows = latin_square()
        return rows[(participant - 1) % len(rows)]
    if how == "random":
        perms = list(itertools.permutations(PAPER_CONDITIONS))
        return perms[int(np.random.default_rng([seed, participant]).integers(len(perms)))]
    return parse_order(how)


@dataclass(frozen=True)
class Step:
    """One step of a participant's protocol: a drive (``practice`` or a condition) or a
    questionnaire about ``system``."""

    kind: str  # "drive" | "questionnaire"
    what: str

    def __str__(self) -> str:
        return f"{self.what} drive" if self.kind == "drive" else f"questionnaire ({self.what})"


def steps(order: Sequence[str]) -> list[Step]:
    """Practice, then each condition, each rated system followed by its questionnaire."""
    out = [Step("drive", PRACTICE)]
    for c in order:
        out.append(Step("drive", c))
        if c in acceptance.SYSTEMS:
            out.append(Step("questionnaire", c))
    return out


def read_protocol(study: Path) -> dict[int, dict]:
    """The participants of ``protocol.json``: ``{participant: {"order": (...), "how": ...}}``.

    :class:`ProtocolError` (one line naming the file) for one that is not a protocol: a
    version other than 1, participants that are not numbers 1-100000, an order that is
    not the three conditions once each.
    """
    path = Path(study) / PROTOCOL
    if not path.exists():
        return {}
    try:
        doc = read_json(path)
        if doc.get("version") != 1 or isinstance(doc.get("version"), bool):
            raise ValueError("version is not 1")
        entries = doc.get("participants")
        if not isinstance(entries, dict):
            raise ValueError("'participants' is not an object")
        out = {}
        for key, entry in entries.items():
            if not (key.isascii() and key.isdigit() and 1 <= int(key) <= 100_000):
                raise ValueError(f"participant {key[:20]!r} is not a number 1-100000")
            order = entry.get("order") if isinstance(entry, dict) else None
            if not isinstance(order, list) or sorted(map(str, order)) != sorted(PAPER_CONDITIONS):
                raise ValueError(f"participant {key}'s order is not the three conditions once")
            out[int(key)] = {"order": tuple(order), "how": str(entry.get("how", ""))}
    except ValueError as err:
        raise ProtocolError(f"{path}: not a participant protocol ({err})") from None
    return out


def record_order(study: Path, participant: int, order: Sequence[str], how: str) -> tuple[str, ...]:
    """The participant's order in ``protocol.json``; a participant keeps their first one."""
    known = read_protocol(study)
    if participant in known:
        first = known[participant]["order"]
        if first != tuple(order) and how not in ("latin", "random"):
            raise ProtocolError(
                f"participant {participant} was started in the order "
                f"{','.join(first)}, not {','.join(order)}"
            )
        return first
    known[participant] = {"order": tuple(order), "how": how}
    doc = {
        "version": 1,
        "participants": {
            str(k): {"order": list(v["order"]), "how": v["how"]} for k, v in sorted(known.items())
        },
    }
    write_json(doc, Path(study) / PROTOCOL)
    return tuple(order)


def is_done(study: Path, plan: dict, participant: int, step: Step) -> bool:
    from hsc_cosim.studies.plan import Session, check_session, driven_by

    if step.kind == "questionnaire":
        return acceptance.answered(study, participant, step.what)
    if step.what == PRACTICE:
        path = practice_dir(study, participant)
        info, reason = verify_run(path)
        return reason is None and driven_by(path, info, "live") is None
    return check_session(study, plan, Session(participant, step.what))[1] is None


def practice_dir(study: Path, participant: int) -> Path:
    return Path(study) / "runs" / f"{participant:02d}-{PRACTICE}"


def set_aside(run: Path) -> Path | None:
    """Move an unfinished drive's directory to ``<run>.attempt<N>`` (the first free N)
    before the step is driven again, so a participant's record is never overwritten;
    None if there is nothing to move. The study analyses only its sessions' own
    directories, so an attempt is kept and never counted."""
    run = Path(run)
    if not run.exists() or not any(p.name != ".lock" for p in run.iterdir()):
        return None
    n = 1
    while run.with_name(f"{run.name}.attempt{n}").exists():
        n += 1
    target = run.with_name(f"{run.name}.attempt{n}")
    run.rename(target)
    return target


def run_protocol(
    study: Path,
    plan: dict,
    participant: int,
    order: Sequence[str],
    drive: Callable[[str, Path, bool], str],
    confirm: Callable[[str], None],
    ask_line: Callable[[str], str],
    say: Callable[[str], None] = print,
) -> str:
    """Run the participant's steps not yet done; how it ended: ``complete``,
    ``input_ended`` or ``interrupted``.

    ``drive(what, run_dir, practice)`` runs one drive and says how it ended: ``done``,
    ``interrupted`` (the protocol stops there) or ``void`` (the pedal was lost: the
    operator is asked to start the step again); ``confirm(message)`` waits for the
    operator before each drive; ``ask_line`` reads the participant's answers. A step's
    unfinished directory is set aside (:func:`set_aside`) before it is driven again.
    ``EOFError`` (the operator's input ended) stops the protocol; it is resumed by
    running it again.
    """
    from hsc_cosim.studies.plan import Session, run_dir

    todo = steps(order)
    for i, step in enumerate(todo, 1):
        if is_done(study, plan, participant, step):
            say(f"[{i}/{len(todo)}] {step}: done")
            continue
        while True:
            try:
                if step.kind == "questionnaire":
                    say(f"[{i}/{len(todo)}] {step}")
                    ratings = acceptance.ask(step.what, ask_line, say)
                    acceptance.store(study, acceptance.row(participant, step.what, ratings))
                    break
                practice = step.what == PRACTICE
                out = (
                    practice_dir(study, participant)
                    if practice
                    else run_dir(study, Session(participant, step.what))
                )
                confirm(
                    f"[{i}/{len(todo)}] participant {participant}: {step}. Press Enter to start."
                )
            except EOFError:  # the operator's input ended (a closed terminal, a script's end)
                say(f"{step}: no more input; run the same command again to resume here")
                return "input_ended"
            kept = set_aside(out)
            if kept is not None:
                say(f"{step}: the unfinished drive is kept in {kept}; driving it again")
            ended = drive(step.what, out, practice)
            if ended == "done":
                break
            if ended != "void":
                say(f"{step}: interrupted; run the same command again to resume here")
                return "interrupted"
            say(
                f"{step}: VOID - the pedal was lost; the drive is incomplete (kept, never "
                "analysed). Check the pedal; the step starts again."
            )
    return "complete"


class ProtocolInterrupted(KeyboardInterrupt):
    """Ctrl-C during a participant's protocol; ``where`` names the step (what was
    recorded is written; running it again resumes)."""

    def __init__(self, where: str) -> None:
        super().__init__(where)
        self.where = where


def run_participant(
    study: Path,
    scn,
    participant: int,
    *,
    overrides: Sequence[str],
    order: tuple[str, tuple[str, ...]],
    practice_s: float,
    setup,
    confirm: Callable[[str], object],
    ask_line: Callable[[str], str],
    on_drive: Callable | None = None,
    started: dict | None = None,
    say: Callable[[str], None] = print,
) -> str:
    """Add the participant to the human study ``study`` and run the protocol's steps not
    yet done (:func:`run_protocol`) on the live set-up ``setup``
    (:class:`hsc_cosim.lab.setup.LiveSetup`), the study locked throughout. ``order``:
    how it was asked and the conditions' order. Returns how the protocol ended;
    :class:`ProtocolInterrupted` on Ctrl-C."""
    from hsc_cosim.models.chain import warm_up
    from hsc_cosim.scenario.load import validate_scenario
    from hsc_cosim.storage.rundir import COMPLETE_ENDINGS, locked
    from hsc_cosim.studies.human import add_participant
    from hsc_cosim.studies.plan import Session, session_scenario
    from hsc_cosim.studies.run import record_invocation

    step = "the start"
    try:
        with locked(study, "study"):
            plan = add_participant(study, scn, participant, PAPER_CONDITIONS, overrides)
            record_invocation(study, started, resumed=True)
            chosen = record_order(study, participant, order[1], order[0])
            say(f"participant {participant}: order {', '.join(chosen)}")
            warm_up(scn)

            def drive(what: str, out: Path, practice: bool) -> str:
                nonlocal step
                step = f"the {what} drive"
                condition = PRACTICE_CONDITION if practice else what
                mine = session_scenario(plan["scenario"], Session(participant, condition))
                if practice:
                    mine["duration_s"] = practice_s
                result = setup.drive(
                    validate_scenario(mine), condition, out, what, overrides=overrides
                )
                if on_drive is not None:
                    on_drive(result)
                ended = result.run_info["ended_by"]
                if ended in COMPLETE_ENDINGS:
                    return "done"
                return "void" if ended == "pedal_lost" else "interrupted"

            def prompt(msg: str) -> None:
                nonlocal step
                step = "a prompt"
                confirm(msg)

            return run_protocol(study, plan, participant, chosen, drive, prompt, ask_line, say)
    except KeyboardInterrupt:
        raise ProtocolInterrupted(step) from None
