"""The API examples in ``examples/`` run as a user runs them and print what they promise
(real SUMO), and the learned plug-in answers as it should."""

from __future__ import annotations

import inspect
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT


def example(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / name), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.sumo
def test_the_ring_session_example_prints_its_metrics(tmp_path):
    p = example("ring_session.py", "--duration-s", "100", "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr
    assert "platoon_speed_std_mps: " in p.stdout and "platoon_speed_std_mps: None" not in p.stdout
    assert (tmp_path / "r" / "metrics.json").is_file()


@pytest.mark.sumo
def test_the_study_example_writes_a_report_and_its_table(tmp_path):
    out = tmp_path / "s"
    args = ("--participants", "2", "--conditions", "automated", "--duration-s", "100")
    p = example("condition_study.py", *args, "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert f"report: {out / 'report.md'}" in p.stdout and (out / "report.md").is_file()
    row = next(line.split() for line in p.stdout.splitlines() if line.startswith("automated"))
    assert math.isfinite(float(row[1]))  # the platoon's speed std over both sessions


def readings(gap_m, speed_mps, leader_mps, t_s=0.0, new=True, memory=None):
    from hsc_cosim.models.plugins import MEMORY, Readings

    n = len(gap_m)
    return Readings(
        t_s,
        np.arange(n),
        np.full(n, new),
        np.asarray(gap_m, dtype=float),
        np.asarray(speed_mps, dtype=float),
        np.asarray(leader_mps, dtype=float),
        np.full(n, 7.0),
        np.zeros((n, MEMORY)) if memory is None else memory,
    )


def test_the_learned_law_runs_the_saved_numbers():
    """The plug-in's defaults are the numbers learned_law.json saved, and it answers as a
    plug-in must (the check every session makes before it starts)."""
    from examples.learned_law import LearnedLaw
    from hsc_cosim.models.plugins import try_law

    saved = json.loads((ROOT / "examples" / "learned_law.json").read_text())
    assert saved["target"] == "examples.learned_law:LearnedLaw"
    law = LearnedLaw()
    assert {k: getattr(law, k) for k in saved["params"]} == saved["params"]
    assert set(inspect.signature(LearnedLaw).parameters) == set(saved["params"])
    try_law(saved["target"], saved["params"])


def test_the_learned_law_slows_for_a_near_leader_and_rises_slowly():
    """Physical behaviour: the command falls with the gap and with the closing speed, never
    exceeds U, falls at once and rises through its lag."""
    from examples.learned_law import LearnedLaw

    law = LearnedLaw(u_mps=5.0, gap0_m=5.0, headway_s=0.0, closing_s=1.0, width_m=2.0, rise_s=4.0)
    cmd = law.target_speeds(readings([3.0, 5.0, 20.0, 1000.0], [4.0] * 4, [4.0] * 4))
    assert np.all(np.diff(cmd) > 0) and cmd[2] == pytest.approx(5.0, abs=1e-5)
    assert cmd[1] == pytest.approx(2.5) and cmd.max() <= 5.0
    closing = law.target_speeds(readings([5.0], [4.0], [2.0]))
    assert closing[0] < cmd[1]  # a leader 2 m/s slower: slow down before the gap shrinks
    memory = np.zeros((1, 8))
    law.target_speeds(readings([3.0], [2.0], [2.0], 0.0, True, memory))  # command low
    low = memory[0, 0]
    up = law.target_speeds(readings([1000.0], [2.0], [2.0], 0.1, False, memory))[0]
    assert low < up < low + (5.0 - low) * 0.1 / 4.0 + 1e-9  # a lag of 4 s over 0.1 s
    down = law.target_speeds(readings([3.0], [2.0], [2.0], 0.2, False, memory))[0]
    assert down == pytest.approx(low)  # it falls at once


def test_every_import_in_the_docs_examples_names_what_exists():
    """A ``from hsc_cosim... import ...`` line in a Python block of the docs or the README
    imports: a name moved to another module breaks the example a user copies."""
    import importlib.util
    import re

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    block = re.compile(r"```python\n(.*?)```", re.S)
    line = re.compile(r"^\s*from (hsc_cosim[\w.]*) import ([\w, ]+)$", re.M)
    missing, seen = [], 0
    for page in pages:
        for code in block.findall(page.read_text()):
            for module, names in line.findall(code):
                for name in (n.strip() for n in names.split(",")):
                    seen += 1
                    found = hasattr(importlib.import_module(module), name)
                    if not (found or importlib.util.find_spec(f"{module}.{name}")):
                        missing.append(f"{page.name}: from {module} import {name}")
    assert seen > 5 and not missing, missing
