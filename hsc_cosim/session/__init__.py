"""A session: the engine's step loop, the ring and the open road, a script's step
listener, and what a session records and writes."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hsc_cosim.models.pedal_sources import PedalInput
    from hsc_cosim.scenario.kinds import AnyScenario
    from hsc_cosim.session.record import RunResult


def run(
    scn: AnyScenario,
    out_dir: Path,
    *,
    condition: str | None = None,
    force: bool = False,
    overrides: Sequence[str] = (),
    stop: threading.Event | None = None,
    pedal_input: PedalInput | None = None,
    fmt: str = "parquet",
    progress: Callable[[float, float], None] | None = None,
) -> RunResult:
    """Run one session of any kind of scenario into ``out_dir`` (the one dispatch on
    :data:`hsc_cosim.scenario.kinds.KINDS`).

    ``condition``: the ring's (default the scenario's); an open road's is its scenario
    key. A set ``stop`` ends the session after the current step (``interrupted``).
    ``pedal_input`` replaces the ring participant's foot; ``fmt``: the tables' format;
    ``progress(t_s, end_s)`` is called as the session advances.
    """
    from hsc_cosim.scenario.kinds import KINDS

    if KINDS[scn.kind].open_road:
        from hsc_cosim.session.open_road import run_open_road_session

        if condition not in (None, scn.condition) or pedal_input is not None:
            raise ValueError("an open road's drivers are its scenario's (condition, no pedal)")
        return run_open_road_session(
            scn, out_dir, force=force, overrides=overrides, stop=stop, progress=progress, fmt=fmt
        )
    from hsc_cosim.session.engine import SessionHooks
    from hsc_cosim.session.ring import run_session

    hooks = SessionHooks(progress=progress, stop=stop)
    return run_session(
        scn,
        condition,
        out_dir,
        fmt=fmt,
        pedal_input=pedal_input,
        hooks=hooks,
        force=force,
        overrides=overrides,
    )
