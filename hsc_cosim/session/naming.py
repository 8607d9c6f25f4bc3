"""Where a session's run goes: its directory named by scenario, condition, seeds and
the settings given."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.schema import Scenario

if TYPE_CHECKING:  # pyarrow is imported after the loop (start-up stays short)
    pass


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
    scn: Scenario, condition: str, trace: Path | None = None, overrides: Sequence[str] = ()
) -> Path:
    """``results/<name>-<condition>-seed<S>[-p<K>-pop<P> | -trace-<file>][-<settings>]``:
    one per session.

    Every setting that makes a different session names a different directory (the ``idm``
    baseline has no participant; other command-line settings: :func:`settings_label`).
    """
    parts = [scn.name, condition, f"seed{scn.seed}"]
    if trace is not None:
        parts.append("trace-" + re.sub(r"[^A-Za-z0-9._-]", "_", trace.stem)[:40])
    elif condition != "idm":
        parts += [f"p{scn.participant}", f"pop{scn.population.seed}"]
    label = settings_label(overrides)
    return Path("results") / "-".join([*parts, label] if label else parts)
