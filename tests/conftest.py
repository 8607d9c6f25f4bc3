"""Shared fixtures: real SUMO sessions run once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from hsc_cosim.config import Scenario, load_scenario
from hsc_cosim.runner import RunResult, run_session

ROOT = Path(__file__).resolve().parents[1]
RING_YAML = ROOT / "scenarios" / "ring.yaml"


@pytest.fixture(scope="session")
def ring_scenario() -> Scenario:
    return load_scenario(RING_YAML)


@pytest.fixture(scope="session")
def session_runs(tmp_path_factory, ring_scenario) -> dict[tuple[str, int], RunResult]:
    """Full 480 s sessions of the default scenario for two seeds, idm and automated.

    The silent failure is off here (its tests are in ``test_conditions_sumo``).
    """
    out = tmp_path_factory.mktemp("runs")
    runs = {}
    no_failure = ring_scenario.failure.model_copy(update={"enabled": False})
    for seed in (1, 2):
        scn = ring_scenario.model_copy(update={"seed": seed, "failure": no_failure})
        for condition in ("idm", "automated"):
            runs[condition, seed] = run_session(scn, condition, out / f"{condition}-{seed}")
    return runs
