"""What a study is, below the code that runs it and the code that analyses it.

A study directory: ``study.json`` (the plan: kind, drivers, scenario, overrides,
sessions, build), ``provenance.json``, ``runs/<session>/`` and the analysis's files. This
module names its files and sessions, reads and checks its plan, and decides whether a
session's run directory is complete and the study's own (:func:`check_session`); both
:mod:`hsc_cosim.studies.run` (running sessions) and :mod:`hsc_cosim.analysis` (reading them)
import it, and it imports neither.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from hsc_cosim import __version__, source_digest
from hsc_cosim.metrics.registry import figure_names
from hsc_cosim.models.haptic_laws import haptic_identity
from hsc_cosim.models.plugins import identity
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.controllers import CONTROLLERS
from hsc_cosim.scenario.kinds import OPEN_ROADS, AnyScenario
from hsc_cosim.scenario.load import Override, set_key, validate_scenario
from hsc_cosim.scenario.schema import MAX_SEED, ScenarioError
from hsc_cosim.storage.atomic import read_json
from hsc_cosim.storage.rundir import RUN_TREE, Tree, verify_run

SESSION_COLUMNS = ("session", "participant", "condition", "status", "reason", "wall_time_s")
MANIFEST = "study.json"
REPORT_FIGURES = (
    "participant_signals",
    "neighbour_speeds",
    "gap_after_failure",
    "time_space",
    "acceptance",  # the ring study's
    "lane_time_space",  # the highway study's: one lane of one session
)
"""The reports' figures that draw no metric of their own (those come from the registry)."""
FIGURES = tuple(
    f"{name}.{ext}" for name in (*REPORT_FIGURES, *figure_names()) for ext in ("png", "pdf")
)
"""Every figure a study's analysis writes in ``figures/`` (the grid's apart)."""
PROVENANCE = "provenance.json"
STUDY_FILES = (
    MANIFEST,
    PROVENANCE,
    "sessions.csv",
    "metrics.csv",
    "stats.csv",
    "summary.csv",
    "report.md",
    "report.html",
    "protocol.json",
    "acceptance.csv",
    "acceptance_stats.csv",
    "analysis.json",
    ".lock",
)
STUDY_TREE: Tree = {
    **dict.fromkeys(STUDY_FILES),
    "figures": {**dict.fromkeys(FIGURES), "grid-*.png": None, "grid-*.pdf": None},
    "runs": {"*": RUN_TREE},
}
"""Everything a study directory may hold: what ``--force`` may replace."""
DERIVED = ("sessions.csv", "metrics.csv", "stats.csv", "summary.csv", "report.md", "report.html")
"""Files rebuilt by every study run and analysis (removed first, so none is ever stale)."""
ANALYSIS = (
    "analysis.json",
    "metrics.csv",
    "stats.csv",
    "summary.csv",
    "acceptance_stats.csv",
    "report.md",
    "report.html",
)
"""The files of a study's analysis (with its figures)."""
RESUME_HINT = "use --resume to continue it, --force to replace it, or another --out"


class StudyError(ScenarioError):
    """A study that cannot be run or analysed as asked; the message is one line.

    A :class:`~hsc_cosim.scenario.schema.ScenarioError`, so that a script catches every input the
    tool refuses (scenario, settings, study arguments, study directory) as one type."""


@dataclass(frozen=True)
class Session:
    """One participant in one condition (ring), or one penetration rate in one
    condition (an open road), with a ``controller.kind`` and a traffic ``seed`` when the
    study varies them. On an open road ``participant`` numbers the sessions (the field
    of ``study.json`` and ``sessions.csv`` keeps its name, so earlier studies resume)."""

    participant: int
    condition: str
    penetration: float | None = None
    controller: str | None = None
    seed: int | None = None
    grid: dict[str, object] | None = None
    """The session's values of the study's parameter grid (``study --grid``), by key."""

    @property
    def name(self) -> str:
        cells = [f"{k}={value_label(v)}" for k, v in (self.grid or {}).items()]
        if self.penetration is None:
            return "-".join([f"{self.participant:02d}-{self.condition}", *cells])
        parts = [f"p{rate_label(self.penetration)}", self.condition, self.controller]
        return "-".join(
            [p for p in parts if p] + ([f"s{self.seed}"] if self.seed is not None else []) + cells
        )


def rate_label(rate: float) -> str:
    """A penetration rate as a directory name: the shortest spelling that reads back as
    the same number (``0.05``, ``0.1234567``), so distinct rates never share a name."""
    short = f"{rate:g}"
    return short if float(short) == rate else repr(float(rate))


def value_label(value: object) -> str:
    """A grid value in a directory name: numbers as :func:`rate_label`, booleans as
    ``true``/``false``, strings as they are (:data:`GRID_VALUE` keeps them names)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return rate_label(float(value)) if isinstance(value, float) else str(value)
    return str(value)


GRID_VALUE = r"[A-Za-z0-9_.+-]{1,40}"
"""What a grid value may be spelt as (it names directories)."""
GRID_AXES = {
    "kind": "the scenario file's",
    "condition": "--conditions",
    "participant": "--participants",
    "penetration": "--penetrations",
}
"""Keys a grid cannot vary: a study's own axes (and the flag that varies them)."""


INERT_AT_ZERO = ("controller.", "sensor.", "population.", "driver.", "pedals.")
"""Open-road keys that act on equipped cars only (their controller, sensor, driver and
pedals: :mod:`hsc_cosim.session.open_road` reads them when it seats an equipped car). At 0 % nobody
is equipped, so a grid of them runs the 0 % sessions once, with the scenario's own
values: the baseline of every value."""


def acts_at_zero(key: str) -> bool:
    """Whether open-road key ``key`` can change a session without equipped cars."""
    return not key.startswith(INERT_AT_ZERO)


def with_grid(todo: Sequence[Session], grid: dict[str, list]) -> list[Session]:
    """Every session once per combination of the grid's values (the cross product, the
    first key outermost); open-road sessions are numbered again.

    An open road's 0 % session takes only the grid keys that act without equipped cars
    (:func:`acts_at_zero`): a grid of controller keys runs it once, and every value's
    rates are paired with it."""
    if not grid:
        return list(todo)
    combos = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    out: dict[str, Session] = {}
    for g in combos:
        for s in todo:
            cell = g if s.penetration != 0 else {k: v for k, v in g.items() if acts_at_zero(k)}
            t = replace(s, grid=cell)
            out.setdefault(t.name, t)
    if any(s.penetration is not None for s in out.values()):
        return [replace(s, participant=i) for i, s in enumerate(out.values(), 1)]
    return list(out.values())


def grid_scenario(scenario: dict, cell: dict[str, object]) -> dict:
    """The study's scenario (a JSON mapping) with a grid cell's values set; a grid of
    ``sumocfg`` names configurations beside the scenario's own (relative to its folder),
    wherever the study runs."""
    scenario = copy.deepcopy(scenario)
    for key, value in cell.items():
        if key == "sumocfg" and isinstance(value, str) and isinstance(scenario.get("sumocfg"), str):
            value = str(Path(scenario["sumocfg"]).parent / value)
        set_key(scenario, key, value)
    return scenario


def check_grid(scenario: dict, grid: dict[str, list], varied: dict[str, str] | None = None) -> None:
    """Every grid value set on the study's scenario (a JSON mapping) and validated as its
    sessions will run it; a one-line :class:`~hsc_cosim.scenario.schema.ScenarioError` naming
    ``--grid KEY`` if one is refused: a key the study varies itself (:data:`GRID_AXES`,
    and ``varied``: key -> the flag), no value, a value that cannot name a directory, or
    two values that name one (``6.0`` and ``6``, ``true`` and ``True``)."""
    import re

    axes = {**GRID_AXES, **(varied or {})}
    for key, values in grid.items():
        if key in axes:
            raise ScenarioError(f"--grid {key}: the study varies it itself ({axes[key]})")
        if not values:
            raise ScenarioError(f"--grid {key}: no value")
        labels = [value_label(v) for v in values]
        bad = next((lab for lab in labels if not re.fullmatch(GRID_VALUE, lab)), None)
        if bad is not None:
            raise ScenarioError(
                f"--grid {key}: {bad[:40]!r} cannot name a directory (letters, digits, ._+- only)"
            )
        twice = next((i for i, lab in enumerate(labels) if lab in labels[:i]), None)
        if twice is not None:
            first = values[labels.index(labels[twice])]
            raise ScenarioError(
                f"--grid {key}: a value twice ({first!r} and "
                f"{values[twice]!r} are both {labels[twice]})"
            )
        for value in values:
            data = grid_scenario(scenario, {key: value})
            validate_scenario(data, f"--grid {key}", (Override(key, value, f"--grid {key}"),))


def ring_sessions(participants: int, conditions: Iterable[str]) -> list[Session]:
    """Participants 1..N, each in every condition; ``idm`` (SUMO drives the ego: nobody's
    drive) once, as participant 1."""
    conds = tuple(conditions)
    nobody = [c for c in conds if not CONDITIONS[c].participant]
    return [Session(1, c) for c in nobody] + [
        Session(k, c) for k in range(1, participants + 1) for c in conds if c not in nobody
    ]


def open_road_sessions(
    penetrations: Iterable[float],
    conditions: Iterable[str],
    controllers: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[Session]:
    """One session per penetration rate, condition, controller and traffic seed.

    Without ``controllers`` (``seeds``) the scenario's own is used and the names leave
    it out. At 0 % nobody is equipped, so the condition and the controller change
    nothing: a study that varies them runs 0 % once per seed (the first condition,
    no controller), the baseline of every line. ``participant`` numbers the sessions.
    """
    conds = tuple(conditions)
    ctrls = tuple(controllers) if controllers else (None,)
    todo: list[Session] = []
    for p in penetrations:
        baseline = p == 0 and (len(conds) > 1 or controllers)
        for c in conds[:1] if baseline else conds:
            for k in (None,) if baseline else ctrls:
                for s in seeds or (None,):
                    todo.append(Session(len(todo) + 1, c, p, k, s))
    return todo


def run_dir(out: Path, s: Session) -> Path:
    return Path(out) / "runs" / s.name


def session_scenario(scenario: dict, s: Session) -> dict:
    """The study's scenario (a JSON mapping) for session ``s``, its grid values set."""
    if s.grid:
        scenario = grid_scenario(scenario, s.grid)
    if s.penetration is None:
        return {**scenario, "participant": s.participant}
    out = {**scenario, "penetration": s.penetration, "condition": s.condition}
    if s.controller is not None:
        out["controller"] = {**scenario.get("controller", {}), "kind": s.controller}
    if s.seed is not None:
        out["seed"] = s.seed
    return out


STUDY_DRIVERS = ("synthetic", "live")
"""Who drives a study's sessions: synthetic participants (``hsc-cosim study``) or people on
a live pedal (``hsc-cosim experiment``, a human study). Each takes only its own runs."""


def make_plan(
    scn: AnyScenario,
    todo: Sequence[Session],
    overrides: Sequence[str] = (),
    drivers: str = "synthetic",
    grid: dict[str, list] | None = None,
) -> dict:
    """What a study is: its ``study.json`` (compared on ``--resume``)."""
    return {
        "kind": scn.kind,
        "drivers": drivers,
        "scenario": scn.model_dump(mode="json"),
        "grid": dict(grid or {}),
        "inputs": study_inputs(scn.model_dump(mode="json"), todo),
        "overrides": list(overrides),
        "sessions": [asdict(s) for s in todo],
        "versions": {"hsc_cosim": __version__, "source_digest": source_digest(), **_law(scn)},
    }


def _law(scn: AnyScenario) -> dict[str, str | None]:
    """The plugin laws' source digests (``--resume`` refuses a study whose law changed)."""
    c, h, laws = scn.controller, scn.haptic, {}
    if c.kind == "plugin":
        laws["controller_plugin"] = identity(c.target, c.params)["source_sha256"]
    if h.kind == "plugin":
        laws["haptic_plugin"] = haptic_identity(h.target, h.params)["source_sha256"]
    return laws


def scenario_inputs(scenario: dict) -> dict[str, str]:
    """The SHA-256 of a ``sumocfg`` scenario's configuration and input files (none for
    the networks the tool builds): part of what a study and its runs are."""
    if scenario.get("kind") != "sumocfg":
        return {}
    from hsc_cosim.scenario.sumo_files import SumocfgError
    from hsc_cosim.scenario.sumocfg import input_digests, read_sumocfg

    try:
        return input_digests(read_sumocfg(scenario["sumocfg"]))
    except (SumocfgError, OSError) as err:
        raise StudyError(f"{scenario['sumocfg']}: {err}") from None


def study_inputs(scenario: dict, todo: Sequence[Session]) -> dict[str, str]:
    """:func:`scenario_inputs` of every configuration the sessions run (one, or one per
    value of a ``sumocfg`` grid)."""
    configs = dict.fromkeys(grid_scenario(scenario, s.grid or {}).get("sumocfg") for s in todo)
    out: dict[str, str] = {}
    for cfg in configs:
        out |= scenario_inputs({**scenario, "sumocfg": cfg})
    return out


def plan_sessions(plan: dict) -> list[Session]:
    return [Session(**s) for s in plan["sessions"]]


def read_plan(out: Path) -> dict:
    """The ``study.json`` of study directory ``out``, checked; :class:`StudyError` if bad."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        raise StudyError(f"{out}: not a study directory (no {MANIFEST})")
    try:
        plan = read_json(path)
        # a study made before the key: human if it holds a participant protocol
        plan.setdefault(
            "drivers", "live" if (Path(out) / "protocol.json").exists() else "synthetic"
        )
        plan.setdefault("grid", {})
        check_plan(plan, f"{path}: scenario")
    except (ValueError, KeyError, TypeError) as err:
        raise StudyError(f"{path}: not a study manifest ({err})") from None
    return plan


def check_plan(plan: dict, source: str = "scenario") -> None:
    """``ValueError`` (or ``KeyError``, ``TypeError``) if ``plan`` is not a study
    :func:`read_plan` can read: checked before a study writes its ``study.json``, so that
    no study is ever left that cannot be analysed or resumed."""
    if plan["drivers"] not in STUDY_DRIVERS:
        raise ValueError(f"drivers {str(plan['drivers'])[:20]!r}")
    scn = validate_scenario(plan["scenario"], source)
    if plan["kind"] != scn.kind or not plan["versions"]["source_digest"]:
        raise ValueError("kind or build does not match its scenario")
    todo = plan_sessions(plan)
    if not todo or len({s.name for s in todo}) < len(todo):
        raise ValueError("no sessions, or a session twice")
    for s in todo:
        highway = s.penetration is not None
        if (
            not isinstance(s.participant, int)
            or isinstance(s.participant, bool)
            or not 1 <= s.participant <= 100_000
            or s.condition not in CONDITIONS
            or highway != (scn.kind in OPEN_ROADS)
            or (highway and not 0 <= s.penetration <= 1)
            or (s.controller is not None and s.controller not in CONTROLLERS)
            or not (s.seed is None or (type(s.seed) is int and 0 <= s.seed <= MAX_SEED))
            or not (s.grid is None or isinstance(s.grid, dict))
        ):
            raise ValueError(f"session {s.name!r} is not one of this study's kind")


def differences(a: object, b: object, key: str = "") -> list[str]:
    """Dotted keys where ``a`` and ``b`` differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            out += differences(a.get(k), b.get(k), f"{key}.{k}" if key else str(k))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in differences(x, y, f"{key}[{i}]")
        ]
    return [] if a == b else [f"{key} {_short(a)} (the study's: {_short(b)})"]


def scenario_differences(a: dict, b: dict) -> list[str]:
    """The dotted scenario keys in which ``a`` differs from ``b`` (the participant aside)."""
    return differences({**a, "participant": 0}, {**b, "participant": 0})


def _short(x: object) -> str:
    """A value in a one-line difference: long text by its ends (two SHA-256 digests stay
    told apart), a long list or mapping by its length."""
    text = str(x)
    if len(text) <= 40:
        return text
    if isinstance(x, list | dict | tuple):
        return f"{len(x)} items"
    return f"{text[:18]}...{text[-18:]}"


def check_session(out: Path, plan: dict, s: Session) -> tuple[dict | None, str | None]:
    """``(run_info, None)`` if session ``s`` of the study is complete and its own, else a reason.

    The run directory must verify, and its scenario, condition and build must be the
    study's (a run left by another study or another version is not this study's data).
    """
    path = run_dir(out, s)
    info, reason = verify_run(path)
    if reason is not None:
        return info, reason
    return info, foreign(path, plan, s, info)


def foreign(path: Path, plan: dict, s: Session, info: dict) -> str | None:
    """Why the run ``info`` at ``path`` is not session ``s`` of the study (None: it is):
    another driver, other settings or condition, other input files, another build."""
    reason = driven_by(path, info, plan["drivers"])
    if reason is not None:
        return reason
    expected = validate_scenario(session_scenario(plan["scenario"], s)).model_dump(mode="json")
    if info.get("scenario") != expected or info.get("condition", s.condition) != s.condition:
        first = (differences(info.get("scenario"), expected) or ["condition"])[0]
        return f"{path}: made with other settings ({first})"
    inputs, known = info.get("inputs") or {}, plan.get("inputs") or {}
    if bool(inputs) != bool(known) or any(known.get(f) != d for f, d in inputs.items()):
        return f"{path}: made from other input files than the study's (edited since)"
    build = info.get("versions", {}).get("source_digest")
    if build != plan["versions"]["source_digest"]:
        return f"{path}: made by another build of hsc-cosim ({build})"
    for key, what in (("controller_plugin", "plugin law"), ("haptic_plugin", "haptic law")):
        law = (info.get(key) or {}).get("source_sha256")
        if law != plan["versions"].get(key):
            return f"{path}: made by another source of the {what} ({law})"
    return None


def driven_by(path: Path, info: dict, drivers: str) -> str | None:
    """Why run ``path`` is not one of a ``drivers`` study's (None: it is): a human study
    takes drives on a live pedal only, a synthetic study synthetic participants only
    (the highway's equipped drivers are synthetic)."""
    driver = info.get("driver")
    if driver == "sumo" and drivers == "synthetic":  # idm: nobody's drive, the baseline
        return None
    if driver != drivers:
        study = "human" if drivers == "live" else "synthetic"
        return f"{path}: driven by {driver or 'an unrecorded driver'}, not a {study} study's run"
    return None


def remove_derived(out: Path) -> None:
    """Delete a study's analysis (tables, report, figures), so that none is ever stale:
    rebuilt by ``hsc-cosim analyze``."""
    for name in ANALYSIS:
        (Path(out) / name).unlink(missing_ok=True)
    for name in FIGURES:
        (Path(out) / "figures" / name).unlink(missing_ok=True)
    for grid_figure in (Path(out) / "figures").glob("grid-*.p[nd][gf]"):
        grid_figure.unlink()


def refuse_human(out: Path, command: str) -> None:
    """:class:`StudyError` if ``out`` holds a human study: people's drives and answers are
    never replaced, resumed or filled by synthetic sessions."""
    if (Path(out) / MANIFEST).exists() or (Path(out) / "protocol.json").exists():
        drivers = "live" if (Path(out) / "protocol.json").exists() else None
        if drivers is None:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                drivers = read_json(Path(out) / MANIFEST).get("drivers")
        if drivers == "live":
            raise StudyError(
                f"{out}: a human study (hsc-cosim experiment): {command} never "
                "writes into it (its drives and answers cannot be redone or "
                "filled by synthetic sessions); use another --out"
            )


def same_study(plan: dict, out: Path) -> None:
    """Refuse (one line, the first difference) to resume ``out`` as another study."""
    stored = read_plan(out)
    diff = [
        d
        for key in ("kind", "drivers", "scenario", "grid", "inputs", "sessions", "versions")
        for d in differences(plan.get(key), stored.get(key), key)
    ]
    diff = [d.removeprefix("scenario.") for d in diff]
    if diff:
        more = f" (+{len(diff) - 1} more)" if len(diff) > 1 else ""
        raise StudyError(f"--resume: {out} is another study: {diff[0]}{more}")


def complete_sessions(out: Path) -> tuple[int, int]:
    """``(complete, total)`` sessions of the study in ``out`` (verified on disk)."""
    plan = read_plan(out)
    todo = plan_sessions(plan)
    return sum(check_session(out, plan, s)[1] is None for s in todo), len(todo)


POPULATIONS = "populations.json"
POPULATIONS_TREE: Tree = {
    **dict.fromkeys(
        (
            POPULATIONS,
            "populations.csv",
            "pooled.csv",
            "pooled_stats.csv",
            "predictive.csv",
            "predictive_check.png",
            "predictive_check.pdf",
            "report.md",
            "analysis.json",
            ".lock",
        )
    ),
    "*": STUDY_TREE,
}
"""A validation directory: one study per population seed (``pop<seed>/``) and the pooled files."""


def read_populations(out: Path) -> list[int] | None:
    """The population seeds of a validation directory, or None if ``out`` is not one."""
    path = Path(out) / POPULATIONS
    if not path.is_file():
        return None
    try:
        seeds = read_json(path)["seeds"]
        if not seeds or not all(isinstance(s, int) and 0 <= s <= 2**31 - 1 for s in seeds):
            raise ValueError("no seeds")
    except (ValueError, KeyError, TypeError) as err:
        raise StudyError(f"{path}: not a list of population seeds ({err})") from None
    return seeds
