"""Stern et al. (2018)'s measures of a set of ring sessions, each against its experiment's
uncontrolled session: the ring report's section and the traffic calibration's table.

An *experiment* is one traffic: a participant of a study (the same cars in every condition)
or a traffic seed. Its uncontrolled session is the reference condition's (``idm``: no
equipped car; else ``manual``: every car driven by a person or SUMO's model). ``tau`` is
that session's mean acceleration standard deviation; every session of the experiment
counts its braking events at that ``tau`` (:func:`hsc_cosim.metrics.stern.events_at`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd
from hsc_cosim.analysis.stats import mean_ci

from hsc_cosim.metrics.stern import events_at

REFERENCES = ("manual", "idm")
"""The uncontrolled condition of an experiment, the first of these a study has: every
participant of a study drives ``manual`` (the ring's cars all driven by people or SUMO's
model), while a study runs ``idm`` once; the traffic calibration pairs ``idm`` (no
equipped car) with each traffic seed."""

MEASURES = (
    ("braking_events_per_vehicle", "braking events per vehicle"),
    ("kappa_per_vehicle_km", "kappa [per vehicle per km]"),
    ("speed_std_all_mps", "speed std of all cars [m/s]"),
    ("density_throughput_veh_per_h", "throughput, density x speed [veh/h]"),
)
"""Stern's measures as the tables show them: column and heading."""


def reference_of(conditions: Iterable[str]) -> str | None:
    """The uncontrolled condition among ``conditions`` (:data:`REFERENCES`), or None."""
    have = set(conditions)
    return next((c for c in REFERENCES if c in have), None)


def stern_rows(sessions: Sequence[dict], n_cars: int, reference: str) -> pd.DataFrame:
    """One row per session with Stern's measures at its experiment's ``tau``.

    ``sessions`` are dicts with ``experiment``, ``condition`` and ``metrics`` (the
    session's ``metrics.json``). An experiment without a complete reference session, or
    whose ``tau`` is below the kept descents' floor, gives NaN events.
    """
    tau_of = {
        s["experiment"]: s["metrics"].get("accel_std_mps2")
        for s in sessions
        if s["condition"] == reference
    }
    rows = []
    for s in sessions:
        m, tau = s["metrics"], tau_of.get(s["experiment"])
        events = events_at(m, tau, n_cars) if tau is not None else None
        per_vehicle, kappa = events if events is not None else (np.nan, np.nan)
        rows.append(
            {
                "experiment": s["experiment"],
                "condition": s["condition"],
                "tau_mps2": np.nan if tau is None else tau,
                "braking_events_per_vehicle": per_vehicle,
                "kappa_per_vehicle_km": kappa,
                "speed_std_all_mps": m.get("speed_std_all_mps", np.nan),
                "density_throughput_veh_per_h": m.get("density_throughput_veh_per_h", np.nan),
            }
        )
    return pd.DataFrame(rows)


def reduction(rows: pd.DataFrame, column: str, condition: str, reference: str) -> tuple:
    """The mean relative change of ``column`` from the reference to ``condition`` over
    the experiments that have both, with its 95 % interval (Student's t) and their count."""
    wide = rows.pivot_table(index="experiment", columns="condition", values=column)
    if condition not in wide or reference not in wide:
        return np.nan, (np.nan, np.nan), 0
    pair = wide[[reference, condition]].dropna()
    pair = pair[pair[reference] != 0]
    change = ((pair[condition] - pair[reference]) / pair[reference]).to_numpy()
    if change.size == 0:
        return np.nan, (np.nan, np.nan), 0
    return float(change.mean()), mean_ci(change, bounds=(-1.0, np.inf)), int(change.size)


def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:+.1f} %"


def stern_table(rows: pd.DataFrame, reference: str) -> list[str]:
    """Markdown lines: per condition the mean of each measure and its relative change
    from the reference with its 95 % interval over the experiments."""
    conds = list(dict.fromkeys(rows["condition"]))
    head = "| condition | " + " | ".join(h for _, h in MEASURES) + " |"
    lines = [head, "|" + "---|" * (len(MEASURES) + 1)]
    for c in conds:
        cells = []
        for col, _ in MEASURES:
            mean = rows.loc[rows["condition"] == c, col].mean()
            text = "n/a" if not np.isfinite(mean) else f"{mean:.3g}"
            if c != reference:
                change, (lo, hi), n = reduction(rows, col, c, reference)
                if n > 1:
                    text += f" ({_pct(change)}, 95 % CI {_pct(lo)} to {_pct(hi)}, n = {n})"
                elif n == 1:
                    text += f" ({_pct(change)}, one pair)"
            cells.append(text)
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return lines


def stern_section(sessions: Sequence[dict], n_cars: int) -> list[str]:
    """The report's section on Stern et al.'s measures, or nothing without a reference."""
    reference = reference_of(s["condition"] for s in sessions)
    if reference is None:
        return []
    rows = stern_rows(sessions, n_cars, reference)
    tau = rows.loc[rows["condition"] == reference, "tau_mps2"].dropna()
    taus = "none complete"
    if len(tau):
        lo, hi = f"{tau.min():.3f}", f"{tau.max():.3f}"
        taus = f"{lo} m/s²" if lo == hi else f"{lo}-{hi} m/s²"
    return [
        "## Stern et al.'s measures",
        "",
        "Computed from every car's trajectory as Stern et al. (2018) define them, each "
        f"session against its participant's `{reference}` session (the uncontrolled one: "
        "every car driven by a person or SUMO's model, the same cars): a braking event is a "
        "car's acceleration falling below -tau, tau the mean over the cars of their "
        f"acceleration std in the `{reference}` session (here {taus}); kappa is the events "
        "per vehicle per km driven. In brackets the mean relative change from the "
        "reference over the participants, with its 95 % interval. The paper's braking "
        "instances (brake presses) are in the tables above.",
        "",
        *stern_table(rows, reference),
        "",
    ]
