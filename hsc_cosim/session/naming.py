"""Where a session's run goes: its directory named by scenario, condition, seeds, the
share of equipped cars and the settings given (one namer for every road)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.kinds import AnyScenario

NAMED_KEYS = ("seed", "participant", "population.seed", "penetration", "condition")
"""Settings every default run directory's name already carries."""


def settings_label(overrides: Sequence[str]) -> str:
    """The command line's other settings as part of a directory name: ``key=value`` joined
    by ``+`` when short and plain, else ``set-`` and 8 hex digits of their SHA-256 (the
    full list is ``run.json``'s ``overrides``); empty without any. (No comma: SUMO reads
    one in a file name as a list separator.)"""
    import hashlib

    rest = [o for o in overrides if o.split("=", 1)[0] not in NAMED_KEYS]
    if not rest:
        return ""
    plain = "+".join(rest)
    if len(plain) <= 48 and re.fullmatch(r"[A-Za-z0-9._=+-]+", plain):
        return plain
    return "set-" + hashlib.sha256("\n".join(rest).encode()).hexdigest()[:8]


def default_out_dir(
    scn: AnyScenario,
    condition: str | None = None,
    trace: Path | None = None,
    overrides: Sequence[str] = (),
    live: bool = False,
) -> Path:
    """``results/<name>-<condition>-...[-<settings>]``: one per session (``live-<condition>``
    for a drive on a live pedal).

    On the ring ``-seed<S>`` and the participant (``-p<K>-pop<P>``; the ``idm`` baseline
    has none) or the pedal trace (``-trace-<file>``); on an open road
    ``-pen<share>-seed<S>``. Every setting that makes a different session names a
    different directory (other command-line settings: :func:`settings_label`).
    ``condition`` defaults to the scenario's.
    """
    condition = condition or scn.condition
    penetration = getattr(scn, "penetration", None)  # an open road's share of equipped cars
    if penetration is not None:
        parts = [scn.name, condition, f"pen{penetration:g}", f"seed{scn.seed}"]
    else:
        parts = [scn.name, f"live-{condition}" if live else condition, f"seed{scn.seed}"]
        if trace is not None:
            parts.append("trace-" + re.sub(r"[^A-Za-z0-9._-]", "_", trace.stem)[:40])
        elif CONDITIONS[condition].participant:
            parts += [f"p{scn.participant}", f"pop{scn.population.seed}"]
    label = settings_label(overrides)
    return Path("results") / "-".join([*parts, label] if label else parts)
