"""A user's law in a study: from their own folder or an installed package's entry point,
over a grid of its params, gated by --expect, and a study that refuses to resume with
another source of the law."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from hsc_cosim.cli import main
from tests.conftest import RING_YAML

LAW = textwrap.dedent(
    """
    import numpy as np

    class Cautious:
        def __init__(self, headway_s=1.5):
            self.headway_s = headway_s

        def target_speeds(self, r):
            return np.clip((r.gap_m - 3.0) / self.headway_s, 0.0, r.speed_limit_mps)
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


@pytest.mark.sumo
def test_an_installed_packages_law_is_found_by_its_entry_point_name(tmp_path, monkeypatch):
    site = tmp_path / "site"
    pkg = site / "smooth_laws"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(LAW)
    info = site / "smooth_laws-1.2.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: smooth-laws\nVersion: 1.2\n")
    (info / "top_level.txt").write_text("smooth_laws\n")
    (info / "entry_points.txt").write_text(
        "[hsc_cosim.controllers]\ncautious = smooth_laws:Cautious\n"
    )
    monkeypatch.syspath_prepend(str(site))
    out = tmp_path / "r"
    assert main(["run", str(RING_YAML), *SHORT, *plugin("cautious"), "--out", str(out)]) == 0
    law = json.loads((out / "run.json").read_text())["controller_plugin"]
    assert law["module"] == "smooth_laws" and law["version"] == "1.2"
    sys.modules.pop("smooth_laws", None)
