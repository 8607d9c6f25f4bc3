"""A study's arguments checked once, for the API and the command line alike.

:func:`study_request` takes Python values (the command line parses its text into them
first) and returns a :class:`StudyRequest` or raises :class:`StudyError` naming the
argument (``participants: ...``; the command line says ``--participants: ...``). Nothing
is written: every check comes before the study directory is touched.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.controllers import CONTROLLERS
from hsc_cosim.scenario.kinds import KINDS, AnyScenario
from hsc_cosim.scenario.open_road import OPEN_ROAD_RATES
from hsc_cosim.scenario.schema import MAX_PARTICIPANTS, MAX_SEED
from hsc_cosim.studies.plan import Session, StudyError, check_grid, open_road_sessions

MAX_WORKERS = 256
MAX_POPULATIONS = 1000


@dataclass(frozen=True, kw_only=True)
class StudyRequest:
    """A study to run: its scenario, sessions and how to run them (all checked)."""

    scn: AnyScenario
    out: Path
    overrides: tuple[str, ...]
    participants: int
    conditions: tuple[str, ...]
    workers: int
    resume: bool
    force: bool
    todo: list[Session] | None
    grid: dict[str, list]
    population_seeds: list[int] | None
    scheduler: str | None
    n_sessions: int = 0
    """The sessions of one study (of each population's), once planned."""


def items(
    value: object, name: str, kind: type | tuple[type, ...], what: str, bools: bool = False
) -> list:
    """An iterable argument as a list of ``kind`` (never a string taken letter by
    letter, never a bool for a number), or a one-line :class:`StudyError` naming
    ``name``."""
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
        raise StudyError(
            f"{name}: a list of {what}, not {type(value).__name__} {str(value)[:40]!r}"
        )
    found = list(value)
    bad = next(
        (x for x in found if not isinstance(x, kind) or (isinstance(x, bool) and not bools)), None
    )
    if bad is not None or not found:
        got = "nothing" if not found else f"{type(bad).__name__} {bad!r}"
        raise StudyError(f"{name}: a list of {what}, without repeats; got {got}")
    return found


def _count(value: object, name: str, hi: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= hi:
        raise StudyError(f"{name}: an int in 1-{hi}, not {value!r}")
    return value


def flag(value: object, name: str) -> bool:
    """``value`` if it is a bool, else a one-line :class:`StudyError` naming ``name``."""
    if not isinstance(value, bool):
        raise StudyError(f"{name}: True or False, not {value!r}")
    return value


def _distinct(values: list, name: str, what: str, ok) -> list:
    if not all(ok(x) for x in values) or len(set(values)) < len(values):
        raise StudyError(f"{name}: distinct {what} (without repeats), not {values[:10]!r}")
    return values


def _seeds(value: object, name: str, most: int = MAX_POPULATIONS) -> list[int]:
    seeds = items(value, name, int, f"seeds in 0-{MAX_SEED}")
    if len(seeds) > most:
        raise StudyError(f"{name}: at most {most} seeds, not {len(seeds)}")
    return _distinct(seeds, name, f"seeds in 0-{MAX_SEED}", lambda x: 0 <= x <= MAX_SEED)


def _grid(grid: object) -> dict[str, list]:
    if grid is None:
        return {}
    if not isinstance(grid, Mapping):
        raise StudyError(
            f"grid: a mapping of scenario keys to lists of values, not {type(grid).__name__}"
        )
    values = {}
    for key, vals in grid.items():
        if not isinstance(key, str):
            raise StudyError(f"grid: the keys are dotted scenario keys, not {key!r}")
        what = "values (str, int, float or bool)"
        values[key] = items(vals, f"grid[{key!r}]", (str, int, float), what, bools=True)
    return values


def _sets(overrides: Iterable[str], key: str) -> bool:
    return any(str(ov).partition("=")[0] == key for ov in overrides)


def _open_road_sessions(
    request: dict, penetrations: object, controllers: object, traffic_seeds: object
) -> list[Session]:
    """The sessions of an open road's study: shares x conditions x controllers x seeds."""
    shares = items(penetrations, "penetrations", (int, float), "shares in [0, 1]")
    rates = _distinct(
        [float(p) + 0.0 for p in shares],
        "penetrations",
        "shares of equipped cars in [0, 1]",
        lambda p: 0 <= p <= 1,
    )
    kinds = None
    if controllers is not None:
        kinds = items(
            controllers, "controllers", str, f"controller kinds ({', '.join(CONTROLLERS)})"
        )
        _distinct(
            kinds,
            "controllers",
            f"controller kinds of {', '.join(CONTROLLERS)}",
            CONTROLLERS.__contains__,
        )
    seeds = None
    if traffic_seeds is not None:
        seeds = _seeds(traffic_seeds, "traffic_seeds", most=10**6)
        if _sets(request["overrides"], "seed"):
            raise StudyError("traffic_seeds: not with the scenario's seed set (choose one)")
    return open_road_sessions(rates, request["conditions"], kinds, seeds)


def _conditions(value: object) -> tuple[str, ...]:
    """The study's conditions (default the paper's three), each known, none twice."""
    from hsc_cosim.scenario.conditions import PAPER_CONDITIONS

    what = f"conditions of {', '.join(CONDITIONS)}"
    conds = items(PAPER_CONDITIONS if value is None else value, "conditions", str, what)
    return tuple(_distinct(conds, "conditions", what, CONDITIONS.__contains__))


def _ring_only(scn: AnyScenario, **arguments: object) -> None:
    """:class:`StudyError` for an open road's argument given to a ring study."""
    for name, value in arguments.items():
        if value is not None:
            raise StudyError(
                f"{name}: does not apply to the {scn.kind} scenario (they apply to open "
                "roads: highway, sumocfg)"
            )


def study_request(
    scn: AnyScenario,
    out: Path,
    *,
    overrides: Iterable[str] = (),
    participants: object = 24,
    conditions: object = None,
    workers: object = 2,
    resume: object = False,
    force: object = False,
    penetrations: object = None,
    controllers: object = None,
    traffic_seeds: object = None,
    grid: object = None,
    population_seeds: object = None,
    scheduler: object = None,
) -> StudyRequest:
    """Check a study's arguments (their types, bounds and the combinations that cannot
    run together) and the sessions they make; :class:`StudyError` naming the first
    argument that cannot be used. ``conditions`` default: the paper's three."""
    if flag(resume, "resume") and flag(force, "force"):
        raise StudyError("resume and force: choose one")
    if scheduler is not None and not (
        isinstance(scheduler, str) and scheduler.startswith("tcp://")
    ):
        raise StudyError(
            f"scheduler: {scheduler!r} is not tcp://HOST:PORT (tls:// needs "
            "certificates, which hsc-cosim does not configure)"
        )
    request = {
        "overrides": tuple(str(ov) for ov in overrides),
        "conditions": _conditions(conditions),
    }
    open_road = KINDS[scn.kind].open_road
    todo = None
    if open_road:
        rates = OPEN_ROAD_RATES if penetrations is None else penetrations
        todo = _open_road_sessions(request, rates, controllers, traffic_seeds)
    else:
        _ring_only(
            scn, penetrations=penetrations, controllers=controllers, traffic_seeds=traffic_seeds
        )
    pops = None
    if population_seeds is not None:
        pops = _seeds(population_seeds, "population_seeds")
        if open_road or scheduler is not None or _sets(request["overrides"], "population.seed"):
            raise StudyError(
                "population_seeds: ring scenarios, without population.seed set or a scheduler"
            )
    grid_values = _grid(grid)
    if grid_values and pops is not None:
        raise StudyError("grid: not with population_seeds")
    varied = {"seed": "traffic_seeds"} if traffic_seeds is not None else {}
    if controllers is not None:
        varied["controller.kind"] = "controllers"
    check_grid(scn.model_dump(mode="json"), grid_values, varied)  # as the sessions run them
    return StudyRequest(
        scn=scn,
        out=out,
        participants=_count(participants, "participants", MAX_PARTICIPANTS),
        workers=_count(workers, "workers", MAX_WORKERS),
        resume=bool(resume),
        force=bool(force),
        todo=todo,
        grid=grid_values,
        population_seeds=pops,
        scheduler=scheduler,
        **request,
    )
