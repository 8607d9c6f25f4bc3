"""A user's haptic law in a study: from their own folder over a grid of its params, a
session it breaks failed with the reason in sessions.csv, a resume refused with another
source of the law; an installed package's law found by its entry point."""

from __future__ import annotations

import json
import sys
import textwrap

import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.models.haptic_laws import haptic_identity
from hsc_cosim.models.plugins import check_scenario
from hsc_cosim.scenario.load import load_scenario, parse_set
from tests.conftest import RING_YAML

LAW = textwrap.dedent(
    """
    import numpy as np

    class Ramp:
        def __init__(self, kh_n_per_rad2=300.0, break_after_s=1e9):
            self.kh, self.break_after_s = kh_n_per_rad2, break_after_s

        def feedback(self, r):
            if r.t_s > self.break_after_s:
                return r.target_rad, np.full(r.car.size, np.nan)
            excess = np.maximum(r.angle_rad - r.target_rad, 0.0)
            return r.target_rad, r.stiffness_n_per_rad + self.kh * excess
    """
)
SHORT = ["--duration", "60", "--set", "failure.enabled=false"]


@pytest.fixture
def user_folder(tmp_path, monkeypatch):
    (tmp_path / "my_pedal.py").write_text(LAW)
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    sys.modules.pop("my_pedal", None)


def plugin(target: str) -> list[str]:
    return ["--set", "haptic.kind=plugin", "--set", f"haptic.target={target}"]


@pytest.mark.sumo
def test_a_study_of_a_users_haptic_law_over_its_params_resumed_only_with_its_source(
    user_folder, capsys
):
    out = user_folder / "s"
    args = [
        "study",
        str(RING_YAML),
        *SHORT,
        *plugin("my_pedal:Ramp"),
        "--participants",
        "1",
        "--conditions",
        "haptic",
        "--grid",
        "haptic.params.break_after_s=20,1000",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert main(args) == 1  # one of its sessions failed
    table = pd.read_csv(out / "sessions.csv").set_index("session")
    assert sorted(table["status"]) == ["failed", "ok"]
    reason = table.loc[table["status"] == "failed", "reason"].iloc[0]
    assert "my_pedal:Ramp" in reason and "stiffness_n_per_rad nan" in reason
    laws = [json.loads((r / "run.json").read_text()) for r in (out / "runs").iterdir()]
    assert {x["haptic_plugin"]["params"]["break_after_s"] for x in laws} == {20, 1000}
    capsys.readouterr()
    (user_folder / "my_pedal.py").write_text(LAW + "\n# tuned\n")
    assert main([*args, "--resume"]) == 2
    assert "versions.haptic_plugin" in capsys.readouterr().err


def test_an_installed_packages_haptic_law_is_found_by_its_entry_point_name(tmp_path, monkeypatch):
    site = tmp_path / "site"
    pkg = site / "pedal_laws"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(LAW)
    info = site / "pedal_laws-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: pedal-laws\nVersion: 0.3\n")
    (info / "top_level.txt").write_text("pedal_laws\n")
    (info / "entry_points.txt").write_text("[hsc_cosim.haptic_laws]\nramp = pedal_laws:Ramp\n")
    monkeypatch.syspath_prepend(str(site))
    scn = load_scenario(RING_YAML, parse_set("haptic.kind=plugin"), parse_set("haptic.target=ramp"))
    check_scenario(scn)
    law = haptic_identity("ramp", {})
    assert law["module"] == "pedal_laws" and law["version"] == "0.3"
    # a target-speed law's group does not name it
    with pytest.raises(ValueError, match="no installed package names a law 'ramp'"):
        check_scenario(
            load_scenario(
                RING_YAML, parse_set("controller.kind=plugin"), parse_set("controller.target=ramp")
            )
        )
    sys.modules.pop("pedal_laws", None)
