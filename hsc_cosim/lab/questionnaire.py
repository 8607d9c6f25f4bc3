"""The Van der Laan acceptance questionnaire: items, scoring, asking, storing.

Van der Laan, Heino & de Waard (1997), *A simple procedure for the assessment of
acceptance of advanced transport telematics*, Transportation Research Part C 5(1):
nine pairs of adjectives, each rated on five points from +2 (the left one) to -2 (the
right one). Items 3, 6 and 8 are printed mirrored (the negative adjective left); their
sign is flipped before scoring. Usefulness is the mean of items 1, 3, 5, 7 and 9,
satisfaction the mean of items 2, 4, 6 and 8 (docs/reading-the-paper.md).

Answers are stored per participant and system in the study directory's
``acceptance.csv`` (the raw ratings as given, both scores), one row per participant and
system, written atomically; an answer given is never replaced. Every row is checked
again when the file is read: a participant number, a rated system, nine integer ratings
from -2 to 2 and the scores they give, no row twice.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path

from hsc_cosim.scenario.conditions import CONDITIONS

ITEMS: tuple[tuple[str, str], ...] = (
    ("useful", "useless"),
    ("pleasant", "unpleasant"),
    ("bad", "good"),
    ("nice", "annoying"),
    ("effective", "superfluous"),
    ("irritating", "likeable"),
    ("assisting", "worthless"),
    ("undesirable", "desirable"),
    ("raising alertness", "sleep-inducing"),
)
"""The nine adjective pairs as presented: a rating of +2 means the left adjective."""
MIRRORED = (3, 6, 8)
USEFULNESS = (1, 3, 5, 7, 9)
SATISFACTION = (2, 4, 6, 8)
SYSTEMS = tuple(n for n, c in CONDITIONS.items() if c.controller)
"""The conditions whose system is rated: those the automation works in (haptic, automated)."""
COLUMNS = (
    "participant",
    "system",
    *(f"item_{i}" for i in range(1, 10)),
    "usefulness",
    "satisfaction",
)
FILE = "acceptance.csv"


class AnswerError(ValueError):
    """An answer that is not a rating; the message is one line."""


RATING = re.compile(r"[+-]?[0-2]")  # ASCII digits only: int() would take '٢' and '２'


def parse_rating(text: str) -> int:
    """One rating: an integer from -2 to +2 written in ASCII (``+2``, ``2``, ``-1`` ...)."""
    t = str(text).strip()
    if not RATING.fullmatch(t):
        shown = repr(t) if len(t) <= 12 else f"{t[:8]!r}... ({len(t)} characters)"
        raise AnswerError(f"{shown} is not a rating: an integer from -2 to 2")
    return int(t)


def scores(ratings: Sequence[int]) -> tuple[float, float]:
    """``(usefulness, satisfaction)`` of the nine ratings as given (Van der Laan 1997)."""
    if len(ratings) != 9:
        raise AnswerError(f"{len(ratings)} ratings, not 9")
    r = [parse_rating(str(x)) for x in ratings]
    keyed = [-x if i + 1 in MIRRORED else x for i, x in enumerate(r)]
    use = sum(keyed[i - 1] for i in USEFULNESS) / len(USEFULNESS)
    sat = sum(keyed[i - 1] for i in SATISFACTION) / len(SATISFACTION)
    return use, sat


def ask(
    system: str, ask_line: Callable[[str], str] = input, say: Callable[[str], None] = print
) -> list[int]:
    """Ask the nine items in the terminal, each until it is a rating; return the ratings."""
    say(f"How do you judge the {system} system? Rate each pair from +2 (left) to -2 (right).")
    out = []
    for i, (left, right) in enumerate(ITEMS, 1):
        while True:
            try:
                out.append(parse_rating(ask_line(f"  {i}. {left} +2 +1 0 -1 -2 {right}: ")))
                break
            except AnswerError as err:
                say(f"  {err}")
    return out


def row(participant: int, system: str, ratings: Sequence[int]) -> dict:
    """One ``acceptance.csv`` row."""
    if system not in SYSTEMS:
        raise AnswerError(f"{system!r} is not a rated system ({', '.join(SYSTEMS)})")
    use, sat = scores(ratings)
    items = {f"item_{i}": int(x) for i, x in enumerate(ratings, 1)}
    return {
        "participant": participant,
        "system": system,
        **items,
        "usefulness": use,
        "satisfaction": sat,
    }


def read(study: Path, participants: Sequence[int] | None = None):
    """The study's answers as a table (empty with the columns when there are none).

    :class:`AnswerError` (one line naming the file) for a file that is not answers: other
    columns, a row that is not an answer, a row twice, or (with ``participants``) a
    participant who is not one of the study's.
    """
    import pandas as pd

    path = Path(study) / FILE
    if not path.exists():
        return pd.DataFrame(columns=list(COLUMNS))
    try:
        table = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (ValueError, OSError, UnicodeDecodeError) as err:
        raise AnswerError(f"{path}: not readable CSV ({str(err).splitlines()[0]})") from None
    if tuple(table.columns) != COLUMNS:
        raise AnswerError(f"{path}: columns are not {', '.join(COLUMNS)}")
    rows = []
    for line, r in enumerate(table.to_dict("records"), 2):  # every row is checked again
        try:
            who = r["participant"].strip()
            if not (who.isascii() and who.isdigit() and 1 <= int(who) <= 100_000):
                raise AnswerError(f"participant {who[:12]!r} is not a number 1-100000")
            if participants is not None and int(who) not in participants:
                raise AnswerError(f"participant {who} is not one of the study's")
            again = row(int(who), r["system"], [r[f"item_{i}"] for i in range(1, 10)])
            given = [float(r[k]) for k in ("usefulness", "satisfaction")]
        except (AnswerError, ValueError) as err:
            raise AnswerError(f"{path} line {line}: not an answer ({err})") from None
        if any(
            not abs(again[k] - v) <= 1e-9
            for k, v in zip(("usefulness", "satisfaction"), given, strict=True)
        ):
            raise AnswerError(
                f"{path} line {line}: participant {who}'s scores do not match their items"
            )
        rows.append(again)
    out = pd.DataFrame(rows, columns=list(COLUMNS))
    twice = out.duplicated(["participant", "system"])
    if twice.any():
        r = out[twice].iloc[0]
        raise AnswerError(f"{path}: participant {r['participant']} rated {r['system']} twice")
    return out


def store(study: Path, entry: dict) -> None:
    """Add one participant's answers for one system to ``acceptance.csv``; an answer
    already given is never replaced (:class:`AnswerError`)."""
    import pandas as pd

    from hsc_cosim.storage.atomic import write_csv

    old = read(study)
    if ((old["participant"] == entry["participant"]) & (old["system"] == entry["system"])).any():
        raise AnswerError(
            f"participant {entry['participant']} has rated {entry['system']} "
            "already: an answer is never replaced"
        )
    table = (
        pd.DataFrame([*old.to_dict("records"), entry], columns=list(COLUMNS))
        .sort_values(["participant", "system"])
        .reset_index(drop=True)
    )
    write_csv(table[list(COLUMNS)], Path(study) / FILE)


def answered(study: Path, participant: int, system: str) -> bool:
    """Whether ``participant`` has rated ``system``."""
    t = read(study)
    return bool(((t["participant"] == participant) & (t["system"] == system)).any())
