"""Shared fixtures: real SUMO sessions run once per test session."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.scenario.schema import RingScenario
from hsc_cosim.session.record import RunResult
from hsc_cosim.session.ring import run_session

ROOT = Path(__file__).resolve().parents[1]
RING_YAML = ROOT / "scenarios" / "ring.yaml"


SHARED_RUNS = (
    "session_runs",  # below: four full ring sessions
    "finished_study",  # tests/studies/test_run.py
    "study",  # tests/analysis/test_report.py: nine full sessions and their report
    "grid_study",  # tests/studies/test_grid.py
    "short_run",  # tests/session/test_open_road.py
    "config_run",  # tests/session/test_session_end.py
    "rate_runs",  # tests/sumo/test_staging.py
)
"""Fixtures that run sessions or a study once for several tests. ``make test`` runs with
``--dist loadgroup``: the tests that use one run on one worker, so it is run once."""


def pytest_configure(config: pytest.Config) -> None:
    """Ctrl-C as a terminal has it, in this process and the commands the tests start.

    A background job of a non-interactive shell (as CI starts ``make test``) inherits
    SIGINT ignored, and so would every command a test starts: a command then keeps it
    ignored, as a background job should, and the tests that press Ctrl-C would test
    nothing."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Each test that uses a fixture of :data:`SHARED_RUNS` joins that fixture's xdist group."""
    for item in items:
        shared = [name for name in SHARED_RUNS if name in getattr(item, "fixturenames", ())]
        if shared:
            module = item.module.__name__ if item.module else ""
            item.add_marker(pytest.mark.xdist_group(f"{module}:{shared[0]}"))


@pytest.fixture(scope="session")
def ring_scenario() -> RingScenario:
    return load_scenario(RING_YAML)


@pytest.fixture(scope="session")
def session_runs(tmp_path_factory, ring_scenario) -> dict[tuple[str, int], RunResult]:
    """Full 480 s sessions of the default scenario for two seeds, idm and automated.

    The silent failure is off here (its tests are in ``tests/session/test_ring_conditions.py``).
    """
    out = tmp_path_factory.mktemp("runs")
    runs = {}
    no_failure = ring_scenario.failure.model_copy(update={"enabled": False})
    for seed in (1, 2):
        scn = ring_scenario.model_copy(update={"seed": seed, "failure": no_failure})
        for condition in ("idm", "automated"):
            runs[condition, seed] = run_session(scn, condition, out / f"{condition}-{seed}")
    return runs


@pytest.fixture
def xvfb():
    """A virtual screen (Debian's xvfb, installed by ``make test``) on a free display."""
    binary = shutil.which("Xvfb")
    assert binary, "Xvfb is missing: make test installs it (apt package xvfb)"
    display = next(
        n
        for n in range(90, 200)
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists()
    )
    proc = subprocess.Popen(
        [binary, f":{display}", "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 10
    while not Path(f"/tmp/.X11-unix/X{display}").exists() and time.time() < deadline:
        time.sleep(0.1)
    yield f":{display}"
    proc.terminate()
    proc.wait(10)
