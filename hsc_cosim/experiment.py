"""The paper's protocol with a participant (section III): practice, three conditions in a
counterbalanced order, the silent failure, the acceptance questionnaire.

One participant at a time, into a study directory with the synthetic studies' layout
(``study.json``, ``runs/<participant>-<condition>/``), so ``hsc-cosim analyze`` works on
it unchanged; the practice drive goes to ``runs/<participant>-practice/`` (outside the
study's sessions: never analysed), the orders to ``protocol.json`` and the answers to
``acceptance.csv`` (:mod:`hsc_cosim.acceptance`).

A step is done when its record is: a session whose run directory verifies and is the
study's (:func:`hsc_cosim.study.check_session`), a practice drive that verifies, an
answered questionnaire. Running the protocol again for a participant skips the steps
done, so a crash or a Ctrl-C resumes with the first step not done.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hsc_cosim import acceptance
from hsc_cosim.files import read_json, verify_run, write_json

CONDITIONS = ("manual", "haptic", "automated")
LETTERS = {"M": "manual", "H": "haptic", "A": "automated"}
PROTOCOL = "protocol.json"
PRACTICE = "practice"


class ProtocolError(ValueError):
    """A protocol that cannot be run as asked; the message is one line."""


def latin_square(conditions: Sequence[str] = CONDITIONS) -> list[tuple[str, ...]]:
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
    if sorted(order) != sorted(CONDITIONS):
        raise ProtocolError(f"--order: latin, random, or the three conditions once each "
                            f"(M,H,A), not {text!r}")  # fmt: skip
    return order


def participant_order(participant: int, how: str, seed: int) -> tuple[str, ...]:
    """The order of participant ``participant``: ``latin`` (row ``(k - 1) mod 6`` of
    :func:`latin_square`), ``random`` (a permutation drawn from ``(seed, k)``, the same
    every time) or an explicit order."""
    if how == "latin":
        rows = latin_square()
        return rows[(participant - 1) % len(rows)]
    if how == "random":
        perms = list(itertools.permutations(CONDITIONS))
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


def record_order(study: Path, participant: int, order: Sequence[str], how: str) -> tuple[str, ...]:
    """The participant's order in ``protocol.json``; a participant keeps their first one."""
    path = Path(study) / PROTOCOL
    doc = read_json(path) if path.exists() else {"version": 1, "participants": {}}
    known = doc["participants"].get(str(participant))
    if known is not None:
        if tuple(known["order"]) != tuple(order) and how not in ("latin", "random"):
            raise ProtocolError(f"participant {participant} was started in the order "
                                f"{','.join(known['order'])}, not {','.join(order)}")  # fmt: skip
        return tuple(known["order"])
    doc["participants"][str(participant)] = {"order": list(order), "how": how}
    write_json(doc, path)
    return tuple(order)


def is_done(study: Path, plan: dict, participant: int, step: Step) -> bool:
    from hsc_cosim.study import Session, check_session

    if step.kind == "questionnaire":
        return acceptance.answered(study, participant, step.what)
    if step.what == PRACTICE:
        return verify_run(practice_dir(study, participant))[1] is None
    return check_session(study, plan, Session(participant, step.what))[1] is None


def practice_dir(study: Path, participant: int) -> Path:
    return Path(study) / "runs" / f"{participant:02d}-{PRACTICE}"


def run_protocol(
    study: Path,
    plan: dict,
    participant: int,
    order: Sequence[str],
    drive: Callable[[str, Path, bool], bool],
    confirm: Callable[[str], None],
    ask_line: Callable[[str], str],
    say: Callable[[str], None] = print,
) -> bool:
    """Run the participant's steps not yet done; whether the protocol is complete.

    ``drive(what, run_dir, practice)`` runs one drive (False: it was interrupted, and
    the protocol stops there); ``confirm(message)`` waits for the operator before each
    drive; ``ask_line`` reads the participant's answers.
    """
    from hsc_cosim.study import Session, run_dir

    todo = steps(order)
    for i, step in enumerate(todo, 1):
        if is_done(study, plan, participant, step):
            say(f"[{i}/{len(todo)}] {step}: done")
            continue
        try:
            if step.kind == "questionnaire":
                say(f"[{i}/{len(todo)}] {step}")
                ratings = acceptance.ask(step.what, ask_line, say)
                acceptance.store(study, acceptance.row(participant, step.what, ratings))
                continue
            practice = step.what == PRACTICE
            out = practice_dir(study, participant) if practice else run_dir(
                study, Session(participant, step.what))  # fmt: skip
            confirm(f"[{i}/{len(todo)}] participant {participant}: {step}. Press Enter to "
                    "start.")  # fmt: skip
        except EOFError:  # the operator's input ended (a closed terminal, a script's end)
            say(f"{step}: no more input; run the same command again to resume here")
            return False
        if not drive(step.what, out, practice):
            say(f"{step}: interrupted; run the same command again to resume here")
            return False
    return True
