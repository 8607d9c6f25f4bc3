"""Every research script in ``experiments/`` answers ``--help`` (its imports resolve and its
options parse) without running anything; the learning example runs tiny on real SUMO."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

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


LEARN = ROOT / "experiments" / "learn_ring_law.py"


def learn(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(LEARN), *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,  # the plug-in's module path is found from the repository's root
    )


@pytest.mark.sumo
def test_the_learning_example_learns_a_law_and_tests_it_on_unseen_seeds(tmp_path):
    """The worked example of docs/learning.md, tiny: one iteration of two candidates on one
    training seed, then the studies on two other seeds against idm and the built-in laws."""
    out = tmp_path / "learn"
    p = learn(
        *("--iterations", "1", "--population", "2", "--elite", "1", "--workers", "1"),
        *("--train-seeds", "1", "--test-seeds", "2-3", "--duration-s", "110"),
        *("--out", str(out)),
    )
    assert p.returncode == 0, p.stderr
    found = json.loads((out / "learned_law.json").read_text())
    assert found["target"] == "examples.learned_law:LearnedLaw"
    box = found["training"]["box"]
    assert set(found["params"]) == set(box)
    assert all(lo <= found["params"][k] <= hi for k, (lo, hi) in box.items())
    assert found["training"]["sessions"] == 2 and found["training"]["train_seeds"] == [1]
    history = (out / "history.csv").read_text().splitlines()
    assert len(history) == 3 and history[0].endswith(",cost,takeovers")
    sessions = pd.read_csv(out / "test_sessions.csv")
    laws = ["idm", "learned", "follower_stopper", "pi_saturation"]
    assert sorted(sessions["law"]) == sorted(laws * 2)
    assert set(sessions["seed"]) == {2, 3} and (sessions["status"] == "ok").all()
    learned = sessions[sessions["law"] == "learned"]
    assert learned["platoon_speed_std_mps"].notna().all()
    evaluation = (out / "evaluation.md").read_text()
    for label in ("idm (no automation)", "learned law (plug-in)", "| follower_stopper |"):
        assert label in evaluation and label in p.stdout
    assert "change vs idm [95 % CI]" in evaluation
    for name in ("study-learned", "study-builtin"):
        assert (out / name / "report.md").is_file()
    assert (out / "figures" / "learning_speed_std.png").is_file()
    assert (out / "figures" / "learning_curve.png").is_file()


def test_the_learning_example_refuses_to_test_on_its_training_seeds(tmp_path):
    out = tmp_path / "learn"
    p = learn("--train-seeds", "1-4", "--test-seeds", "4-6", "--out", str(out))
    assert p.returncode == 2
    assert p.stderr.strip() == (
        "learn_ring_law: --test-seeds: [4] are training seeds too (test on unseen traffic)"
    )
    assert not out.exists()


def test_the_learning_example_refuses_a_law_it_cannot_build(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"target": "examples.learned_law:LearnedLaw", "params": {"width_m": -1}})
    )
    out = tmp_path / "learn"
    p = learn("--stage", "evaluate", "--params", str(bad), "--out", str(out))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert p.stderr.startswith(f"learn_ring_law: --params {bad}: controller.target ")
    assert "ValueError building it" in p.stderr
    assert not out.exists()


def test_the_learning_example_replaces_only_a_directory_it_made(tmp_path):
    out = tmp_path / "learn"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    p = learn("--out", str(out), "--force")
    assert p.returncode == 2
    assert p.stderr.strip() == (
        f"learn_ring_law: --out {out}: not made by this script (no learn.json): not replaced"
    )
    assert [f.name for f in out.iterdir()] == ["notes.txt"]
