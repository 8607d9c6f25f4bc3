"""A plugin haptic law on a live pedal: the commands on the wire are the law's (target,
stiffness, added force), the law reads the live pedal's position, and a bad law is
refused before the pedal is opened."""

from __future__ import annotations

import json

import pytest

from hsc_cosim.cli import main
from hsc_cosim.lab.wire import DatagramError, encode_command, parse_command
from hsc_cosim.storage.rundir import read_table
from tests.conftest import RING_YAML
from tests.lab.test_live import TRAVEL, K, live_session


class Marked:
    """Answers that tell the law apart from eq. 4: the target half the travel, a
    stiffness and a force that grow with the pedal's angle."""

    def feedback(self, r):
        return (
            0.0 * r.angle_rad + 0.5 * r.travel_rad,
            0.5 * r.stiffness_n_per_rad + 100.0 * r.angle_rad,
            2.5 + 10.0 * r.angle_rad,
        )


class Raises:
    def feedback(self, r):
        raise RuntimeError("no pedal law today")


def scenario_with(tmp_path, target: str):
    path = tmp_path / "ring_law.yaml"
    law = f'haptic: {{kind: plugin, target: "{target}", rate: substep}}\n'
    path.write_text(RING_YAML.read_text() + "\n" + law)
    return path


def test_the_added_force_is_a_command_field_when_a_law_gives_it():
    cmd = json.loads(encode_command(1, 0.5, 80.0, 0.5, 4.0, 9.0, 5.0, False, False, 3.25))
    assert cmd["accelerator_feedback_force_n"] == 3.25 and cmd["accelerator_stiffness"] == 80.0
    assert parse_command(encode_command(1, 0.5, 80.0, 0.5, 4.0, 9.0, 5.0, False))
    bad = json.dumps({**cmd, "accelerator_feedback_force_n": "strong"}).encode()
    with pytest.raises(DatagramError, match="accelerator_feedback_force_n"):
        parse_command(bad)


def test_a_bad_law_is_refused_before_the_pedal_is_opened(tmp_path, capsys):
    path = scenario_with(tmp_path, "tests.lab.test_live_haptic_law:Raises")
    out = tmp_path / "r"
    args = ["live", str(path), "--condition", "haptic", "--listen", "127.0.0.1:0"]
    assert main([*args, "--out", str(out)]) == 2  # no pedal is waited for
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no pedal law today" in err[0] and "haptic.target" in err[0]
    assert not out.exists()


@pytest.mark.sumo
def test_the_commands_on_the_wire_are_the_laws(tmp_path):
    path = scenario_with(tmp_path, "tests.lab.test_live_haptic_law:Marked")
    out, commands, run = live_session(tmp_path, "haptic", "constant:0.5", scenario=path)
    assert run["haptic_plugin"]["target"] == "tests.lab.test_live_haptic_law:Marked"
    assert len(commands) > 100 and all(not c["automation"] for c in commands)
    pressed = 0
    for c in commands:  # the pedal's angle: 0 before its first datagram, then 0.5 of travel
        assert c["accelerator_target"] == 0.5
        angle = (c["accelerator_stiffness"] - 0.5 * K) / 100.0
        assert angle == pytest.approx(0.0, abs=1e-6) or angle == pytest.approx(0.5 * TRAVEL)
        assert c["accelerator_feedback_force_n"] == pytest.approx(2.5 + 10.0 * angle, abs=1e-5)
        pressed += angle > 0.1
    assert pressed > 100
    ego = read_table(out, "ego")  # what the pedal was told is what was recorded
    assert (ego["accelerator_target"] == 0.5).all()
