"""The Van der Laan acceptance questionnaire: items, scoring, asking, storing.

Van der Laan, Heino & de Waard (1997), *A simple procedure for the assessment of
acceptance of advanced transport telematics*, Transportation Research Part C 5(1):
nine pairs of adjectives, each rated on five points from +2 (the left one) to -2 (the
right one). Items 3, 6 and 8 are printed mirrored (the negative adjective left); their
sign is flipped before scoring. Usefulness is the mean of items 1, 3, 5, 7 and 9,
satisfaction the mean of items 2, 4, 6 and 8 (``../shared/SPEC-NOTES.md``).

Answers are stored per participant and system in the study directory's
``acceptance.csv`` (the raw ratings as given, both scores), one row per participant and
system; a new answer replaces the old row, written atomically.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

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
SYSTEMS = ("haptic", "automated")
"""The conditions whose system is rated (the manual condition has none)."""
COLUMNS = ("participant", "system", *(f"item_{i}" for i in range(1, 10)), "usefulness",
           "satisfaction")  # fmt: skip
FILE = "acceptance.csv"


class AnswerError(ValueError):
    """An answer that is not a rating; the message is one line."""


def parse_rating(text: str) -> int:
    """One rating: an integer from -2 to +2 (``+2``, ``2``, ``-1`` ...)."""
    t = text.strip()
    try:
        value = int(t)
    except ValueError:
        raise AnswerError(f"{t!r} is not a rating: an integer from -2 to 2") from None
    if not -2 <= value <= 2:
        raise AnswerError(f"{value} is not a rating: an integer from -2 to 2")
    return value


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
    return {"participant": participant, "system": system, **items, "usefulness": use,
            "satisfaction": sat}  # fmt: skip


def read(study: Path):
    """The study's answers as a table (empty with the columns when there are none)."""
    import pandas as pd

    path = Path(study) / FILE
    if not path.exists():
        return pd.DataFrame(columns=list(COLUMNS))
    table = pd.read_csv(path)
    if tuple(table.columns) != COLUMNS:
        raise AnswerError(f"{path}: columns are not {', '.join(COLUMNS)}")
    for r in table.to_dict("records"):  # every stored row is checked again on reading
        try:
            again = row(int(r["participant"]), str(r["system"]),
                        [r[f"item_{i}"] for i in range(1, 10)])  # fmt: skip
        except (AnswerError, ValueError) as err:
            raise AnswerError(f"{path}: a row is not an answer ({err})") from None
        if any(abs(again[k] - float(r[k])) > 1e-9 for k in ("usefulness", "satisfaction")):
            raise AnswerError(f"{path}: participant {r['participant']}'s scores do not match "
                              "their items")  # fmt: skip
    return table


def store(study: Path, entry: dict) -> None:
    """Add (or replace) one participant's answers for one system in ``acceptance.csv``."""
    import pandas as pd

    from hsc_cosim.files import write_csv

    old = read(study)
    same = (old["participant"] == entry["participant"]) & (old["system"] == entry["system"])
    rows = [*old[~same].to_dict("records"), entry]
    table = (
        pd.DataFrame(rows, columns=list(COLUMNS))
        .sort_values(["participant", "system"])
        .reset_index(drop=True)
    )
    write_csv(table[list(COLUMNS)], Path(study) / FILE)


def answered(study: Path, participant: int, system: str) -> bool:
    """Whether ``participant`` has rated ``system``."""
    t = read(study)
    return bool(((t["participant"] == participant) & (t["system"] == system)).any())
