"""The workflow template for a user's own repository (examples/ci/) passes actionlint, and
its run-steps, executed as the runner would in a copy of the template's repository, install
from the requirements without a download, run the study on the real SUMO and leave the
JUnit report the publish step uploads; a bound made impossible fails the step."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT
from tests.test_workflow import actionlint

TEMPLATE = ROOT / "examples" / "ci"
WORKFLOW = TEMPLATE / "hsc-cosim-gate.yml"


def _steps() -> list[dict]:
    (job,) = yaml.safe_load(WORKFLOW.read_text())["jobs"].values()
    return job["steps"]


def test_the_template_passes_actionlint_and_needs_no_apt_or_browser():
    p = actionlint(WORKFLOW)
    assert p.returncode == 0, p.stdout
    runs = " ".join(s.get("run", "") for s in _steps())
    for word in ("apt", "chromium", "playwright", "xvfb", "sudo"):
        assert word not in runs
    uses = [s["uses"].split("@")[0] for s in _steps() if "uses" in s]
    assert uses == ["actions/checkout", "actions/setup-python", "actions/upload-artifact"]
    assert "--junit results/junit.xml" in runs and "--expect" in runs


def _run_steps(repo: Path, edit=lambda script: script) -> list[subprocess.CompletedProcess]:
    """Every ``run:`` step in ``repo`` as GitHub's runner runs it (bash -eo pipefail), with
    this environment's Python first on the PATH and pip kept off the network (the
    requirements must already be satisfied: nothing is downloaded)."""
    env = os.environ | {
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "PIP_NO_INDEX": "1",
        "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    }
    done = []
    for step in _steps():
        if "run" in step:
            cmd = ["bash", "--noprofile", "--norc", "-eo", "pipefail", "-c", edit(step["run"])]
            done.append(subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True))
            if done[-1].returncode:
                break
    return done


def _repo(tmp_path: Path) -> Path:
    """A user's repository: the template's requirements and scenario at its top."""
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("requirements.txt", "scenario.yaml"):
        shutil.copy(TEMPLATE / name, repo / name)
    return repo


def _published(repo: Path) -> list[Path]:
    (upload,) = [s for s in _steps() if s.get("uses", "").startswith("actions/upload-artifact")]
    assert upload["if"] == "always()"  # the report is published when the gate fails too
    return [repo / line.strip() for line in upload["with"]["path"].splitlines() if line.strip()]


@pytest.mark.sumo
def test_the_templates_steps_run_the_gate_and_leave_what_it_publishes(tmp_path):
    repo = _repo(tmp_path)
    install, study = _run_steps(repo)
    assert install.returncode == 0, install.stdout + install.stderr
    assert "Requirement already satisfied: hsc-cosim" in install.stdout
    assert study.returncode == 0, study.stdout + study.stderr
    lines = [ln for ln in study.stdout.splitlines() if ln.startswith("expect ")]
    assert len(lines) == 3 and all(ln.endswith(": ok") for ln in lines), lines
    assert "pairs (by seed)" in lines[1]
    assert all(p.is_file() for p in _published(repo)), _published(repo)
    suite = ET.parse(repo / "results" / "junit.xml").getroot()
    assert suite.get("tests") == "3" and suite.get("failures") == "0"
    props = {p.get("name") for p in suite.findall("testcase")[1].iter("property")}
    assert {"estimate", "ci_low", "ci_high", "n", "baseline"} <= props


@pytest.mark.sumo
def test_the_gate_fails_the_job_when_a_bound_is_not_met(tmp_path):
    repo = _repo(tmp_path)
    *_, study = _run_steps(repo, lambda s: s.replace("share=0:+50%", "share=0:-50%"))
    assert study.returncode == 1, study.stdout + study.stderr
    suite = ET.parse(repo / "results" / "junit.xml").getroot()
    assert suite.get("failures") == "1"
    (failed,) = [c for c in suite.findall("testcase") if c.find("failure") is not None]
    assert failed.get("name") == "0.2:speed_std_mps<=share=0:-50%"
    assert all(p.is_file() for p in _published(repo))
