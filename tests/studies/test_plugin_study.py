"""A user's law in a study: from their own folder or an installed package's entry point,
over a grid of its params, gated by --expect (which fails once its params are made
worse), and a study that refuses to resume with another source of the law."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hsc_cosim.cli import main
from tests.conftest import RING_YAML, ROOT

LAW = textwrap.dedent(
    """
    import numpy as np

    class Cautious:
        def __init__(self, headway_s=1.5):
            self.headway_s = headway_s

        def target_speeds(self, r):
            return np.clip((r.gap_m - 2.0) / self.headway_s, 0.0, r.speed_limit_mps)
    """
)
SHORT = ["--duration", "60", "--set", "failure.enabled=false"]


@pytest.fixture
def user_folder(tmp_path, monkeypatch):
    """A user's project: their law beside their work, the command run from there."""
    (tmp_path / "my_laws.py").write_text(LAW)
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    sys.modules.pop("my_laws", None)


def plugin(target: str) -> list[str]:
    return ["--set", "controller.kind=plugin", "--set", f"controller.target={target}"]


def test_a_bad_law_is_refused_before_anything_is_written(user_folder, capsys):
    out = user_folder / "r"
    assert main(["run", str(RING_YAML), *SHORT, *plugin("my_laws:Nope"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "my_laws:Nope" in err and "has no Nope" in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.sumo
def test_a_study_of_a_users_law_over_its_params_gated_and_resumed_only_with_its_source(
    user_folder, capsys
):
    out = user_folder / "s"
    args = [
        "study",
        str(RING_YAML),
        *SHORT,
        *plugin("my_laws:Cautious"),
        "--participants",
        "1",
        "--conditions",
        "automated,haptic",
        "--grid",
        "controller.params.headway_s=1.0,2.0",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    assert main([*args, "--expect", "automated:collisions<=0"]) == 0
    said = capsys.readouterr().out
    assert "4/4 sessions complete" in said and "expect automated:collisions<=0" in said
    runs = sorted((out / "runs").iterdir())
    laws = {
        json.loads((r / "run.json").read_text())["controller_plugin"]["params"]["headway_s"]
        for r in runs
    }
    assert laws == {1.0, 2.0}
    (user_folder / "my_laws.py").write_text(LAW + "\n# tuned\n")
    assert main([*args, "--resume"]) == 2
    assert "versions.controller_plugin" in capsys.readouterr().err


PACKAGE = textwrap.dedent(
    """
    [build-system]
    requires = ["setuptools>=61"]
    build-backend = "setuptools.build_meta"

    [project]
    name = "smooth-laws"
    version = "1.2"

    [project.entry-points."hsc_cosim.controllers"]
    smooth = "smooth_laws:VectorFollowerStopper"
    """
)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A user's own package, installed by pip (into a folder of its own) as their
    repository's CI would: the FollowerStopper of ``examples/laws.py`` named by an entry
    point."""
    src = tmp_path_factory.mktemp("smooth-laws")
    (src / "pyproject.toml").write_text(PACKAGE)
    (src / "src" / "smooth_laws").mkdir(parents=True)
    (src / "src" / "smooth_laws" / "__init__.py").write_text(
        (ROOT / "examples" / "laws.py").read_text()
    )
    site = src / "site"
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target"]
    subprocess.run([*pip, str(site), str(src)], check=True, capture_output=True)
    return site


@pytest.mark.sumo
def test_an_installed_packages_law_runs_a_study_over_its_params_and_its_gate_fails_worse(
    installed, tmp_path
):
    """Two conditions x a grid over one param, gated on the wave; the same gate fails
    once the thresholds are made worse (the jam is then not dissipated). Run as a user
    would: a fresh process, the package on its path, not in the folder."""
    env = {**os.environ, "PYTHONPATH": str(installed)}
    wave = "--expect=automated:platoon_speed_std_mps<=1.0"
    law = [*plugin("smooth"), "--set", "controller.rate=substep", "--set", "failure.enabled=false"]

    def study(out: str, *extra: str) -> subprocess.CompletedProcess:
        cli = [sys.executable, "-m", "hsc_cosim.cli", "study", str(RING_YAML), *law]
        args = ["--participants", "1", "--conditions", "automated,haptic", "--workers", "2"]
        return subprocess.run(
            [*cli, *args, "--out", str(tmp_path / out), *extra],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )

    good = study("good", "--grid", "controller.params.d_3_mps2=0.5,0.75", wave)
    assert good.returncode == 0, good.stdout + good.stderr
    assert "4/4 sessions complete" in good.stdout and ": ok" in good.stdout
    runs = sorted((tmp_path / "good" / "runs").iterdir())
    laws = [json.loads((r / "run.json").read_text())["controller_plugin"] for r in runs]
    assert {law["params"]["d_3_mps2"] for law in laws} == {0.5, 0.75}
    assert {(law["distribution"], law["version"], law["module"]) for law in laws} == {
        ("smooth-laws", "1.2", "smooth_laws")
    }
    report = (tmp_path / "good" / "report.md").read_text()
    named = [line for line in report.splitlines() if line.startswith("- **Controller plug-in**")]
    assert len(named) == 1 and "`smooth` (module `smooth_laws`, smooth-laws 1.2" in named[0]
    assert '{"d_3_mps2": 0.5}' in named[0] and '{"d_3_mps2": 0.75}' in named[0]
    tight = [f"--set=controller.params.dx0_{i}_m={x}" for i, x in ((1, 0.5), (2, 0.75), (3, 1.0))]
    worse = study("worse", *tight, wave)
    assert worse.returncode == 1, worse.stdout + worse.stderr
    assert "expect automated:platoon_speed_std_mps<=1" in worse.stdout
    assert "FAILED" in worse.stdout
