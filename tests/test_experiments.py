"""Every research script in ``experiments/`` answers ``--help`` (its imports resolve and its
options parse) without running anything."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT

SCRIPTS = sorted((ROOT / "experiments").glob("*.py"))


def test_every_research_script_answers_help():
    assert len(SCRIPTS) >= 9  # the scripts behind the evidence pages
    procs = {
        s.name: subprocess.Popen(
            [sys.executable, str(s), "--help"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for s in SCRIPTS
    }
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0 and out.startswith("usage: "), f"{name}: {err}"
