"""Session jobs for the study tests; module-level so that worker processes can import them."""

import os

from hsc_cosim.studies.plan import Session
from hsc_cosim.studies.workers import run_one


def crash_participant_2(scenario: dict, s: Session, out: str, overrides=()) -> dict:
    """Like ``run_one``, but participant 2's worker process dies."""
    if s.participant == 2:
        os._exit(13)
    return run_one(scenario, s, out, overrides)
