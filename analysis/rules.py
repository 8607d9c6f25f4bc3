"""Whether equipped cars keep the rules plain cars keep: a study's red-light passes,
emergency brakings, junction collisions and teleports, plain and equipped cars apart.

Per line (controller, condition) and share of equipped cars, pooled over the traffic
seeds: each group's count and its rate per exposure (red-light passes per signal pass;
the other events per hour driven after the warm-up). Equipped cars are compared with
the plain cars of the same sessions (with the 0 % sessions' where no plain car drives):
given the total count ``n = a + b`` of the two groups, the equipped count ``a`` is
binomial with the equipped share of the exposure ``p0`` if both groups break the rule at
the same rate (the conditional test of two Poisson rates, Przyborowski & Wilenski
1940); the report warns when ``P(X >= a) < 0.05``.
"""

from __future__ import annotations

import pandas as pd
from hsc_cosim.analysis.stats import ALPHA

RULES = (
    (
        "red-light passes",
        "red_light_passes",
        "equipped_red_light_passes",
        "signal_passes",
        "equipped_signal_passes",
        "signal passes",
    ),
    (
        "emergency brakings",
        "emergency_brakings",
        "equipped_emergency_brakings",
        "plain_vehicle_h",
        "equipped_vehicle_h",
        "h",
    ),
    (
        "junction collisions",
        "junction_collisions",
        "equipped_junction_collisions",
        "plain_vehicle_h",
        "equipped_vehicle_h",
        "h",
    ),
    ("teleports", None, "equipped_teleports", "plain_vehicle_h", "equipped_vehicle_h", "h"),
)
"""(name, plain count, equipped count, plain exposure, equipped exposure, its unit); the
plain teleports are SUMO's teleports less the equipped cars'."""


def _totals(d: pd.DataFrame, rule: tuple) -> tuple[float, float, float, float] | None:
    """Plain count, equipped count, plain exposure, equipped exposure of sessions ``d``
    (None if a column is missing)."""
    _, plain, eq, plain_x, eq_x, _ = rule
    need = [c for c in (plain or "teleports", eq, plain_x, eq_x) if c]
    if any(c not in d or not d[c].notna().any() for c in need):
        return None

    def total(col: str) -> float:
        return float(pd.to_numeric(d[col], errors="coerce").fillna(0).sum())

    a = total(eq)
    b = total(plain) if plain else total("teleports") - a
    return b, a, total(plain_x), total(eq_x)


def excess_p(a: float, b: float, x_a: float, x_b: float) -> float:
    """One-sided p of ``a`` equipped events against ``b`` plain ones at exposures
    ``x_a`` and ``x_b`` (see the module docstring); 1 without events or exposure."""
    from scipy.stats import binom

    n = round(a + b)
    if n == 0 or x_a <= 0 or x_b <= 0:
        return 1.0
    return float(binom.sf(round(a) - 1, n, x_a / (x_a + x_b)))


def _rate(count: float, exposure: float, unit: str) -> str:
    if exposure <= 0:
        return "-"
    if unit == "signal passes":
        return f"{count:g} ({1000.0 * count / exposure:.3g} per 1000 signal passes)"
    return f"{count:g} ({count / exposure:.3g} per {unit})"


def rules_section(ok: pd.DataFrame) -> tuple[list[str], list[str]]:
    """The report's section on the rules (a table) and its warnings, one per rule and
    line where equipped cars break it more often than plain cars; nothing when no session
    has the counts (a built road)."""
    if "equipped_vehicle_h" not in ok or not ok["equipped_vehicle_h"].notna().any():
        return [], []
    base = ok[ok["penetration"] == 0]
    lines = [
        "## Rules: equipped and plain cars",
        "",
        "Counts over the traffic seeds (rate); equipped cars compared with the plain "
        "cars of the same sessions (with the 0 % sessions' where none drives): a "
        f"warning where equipped cars break a rule more often (one-sided p < {ALPHA:g}, "
        "conditional test of two Poisson rates).",
        "",
        "| controller | condition | equipped [%] | rule | plain cars | equipped cars | p |",
        "|---|---|---|---|---|---|---|",
    ]
    warnings = []
    eq = ok[ok["penetration"] > 0]
    for (ctrl, cond, pen), d in eq.groupby(["controller", "condition", "penetration"]):
        for rule in RULES:
            totals = _totals(d, rule)
            if totals is None:
                continue
            b, a, x_b, x_a = totals
            if x_b <= 0 and len(base):  # no plain car: the 0 % sessions' plain cars
                ref = _totals(base, rule)
                if ref is not None:
                    b, x_b = ref[0], ref[2]
            p = excess_p(a, b, x_a, x_b)
            name, unit = rule[0], rule[5]
            lines.append(
                f"| {ctrl} | {cond} | {100 * pen:g} | {name} | {_rate(b, x_b, unit)} "
                f"| {_rate(a, x_a, unit)} | {p:.3g} |"
            )
            if p < ALPHA:
                warnings.append(
                    f"> **Equipped cars break a rule plain cars keep**: {name}, "
                    f"{ctrl} {cond} at {100 * pen:g} %: {_rate(a, x_a, unit)} "
                    f"against {_rate(b, x_b, unit)} of plain cars "
                    f"(p = {p:.2g})."
                )
    return [*lines, ""], [line for w in warnings for line in (w, "")]
