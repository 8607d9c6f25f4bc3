"""A researcher's own ``.sumocfg``: read, refused in one line, staged into a run directory and
run by the real SUMO without writing into the user's folder; the equipped draw is nested."""

from __future__ import annotations

import subprocess

import pytest
import sumolib

from hsc_cosim.config import HighwayScenario
from hsc_cosim.highway import build_road
from hsc_cosim.sumocfg import SumocfgError, equipped, read_sumocfg, stage

pytestmark = pytest.mark.sumo  # the fixture builds its network with SUMO's netconvert


@pytest.fixture
def user_folder(tmp_path):
    """A user's scenario folder: a network, routes, a detector writing beside itself, GUI
    settings and a tripinfo output named in the configuration."""
    folder = tmp_path / "mine"
    (folder / "net").mkdir(parents=True)
    scn = HighwayScenario(duration_s=60.0, network={"length_m": 1500.0, "ramp_at_m": 600.0},
                          jam_trigger={"enabled": False})
    hw = build_road(scn, folder / "net", folder / "net" / "demand.rou.xml", {})
    lane = f"{hw.main_route[0]}_0"
    (folder / "det.add.xml").write_text(
        f'<additional><inductionLoop id="d0" lane="{lane}" pos="50" period="30" '
        f'file="det_out.xml"/></additional>\n')  # fmt: skip
    (folder / "view.xml").write_text("<viewsettings/>\n")
    (folder / "my.sumocfg").write_text(f"""<configuration>
  <input>
    <net-file value="net/{hw.net_file.name}"/>
    <route-files value="net/demand.rou.xml"/>
    <additional-files value="det.add.xml"/>
  </input>
  <time><begin value="0"/><end value="60"/><step-length value="0.1"/></time>
  <output><tripinfo-output value="trips.xml"/></output>
  <gui_only><gui-settings-file value="view.xml"/><start value="true"/></gui_only>
</configuration>
""")
    return folder


def test_a_configuration_is_read_as_sumo_reads_it(user_folder):
    cfg = read_sumocfg(user_folder / "my.sumocfg")
    assert cfg.number("end") == 60.0 and cfg.number("step-length") == 0.1
    assert [p.name for p in cfg.input_files()][1:] == ["demand.rou.xml", "det.add.xml"]
    assert all(p.is_absolute() and p.is_file() for p in cfg.input_files())


def test_a_staged_configuration_runs_and_writes_only_into_the_run(user_folder, tmp_path):
    before = sorted(p.name for p in user_folder.rglob("*"))
    staged, changes = stage(read_sumocfg(user_folder / "my.sumocfg"), tmp_path / "run" / "sumo")
    assert set(changes["dropped"]) == {"gui-settings-file", "start"}
    assert changes["redirected"] == {"tripinfo-output": "sumo/outputs/trips.xml"}
    subprocess.run([sumolib.checkBinary("sumo"), "-c", str(staged), "--no-step-log", "true"],
                   check=True, capture_output=True)  # fmt: skip
    run = tmp_path / "run" / "sumo"
    assert (run / "outputs" / "trips.xml").is_file() and (run / "inputs" / "det_out.xml").is_file()
    assert sorted(p.name for p in user_folder.rglob("*")) == before  # nothing written there


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace('"det.add.xml"', '"gone.add.xml"'), "gone.add.xml does not exist"),
    (lambda t: t.replace("<input>", '<input><remote-port value="8813"/>'),
     "remote-port: cannot be honoured"),
    (lambda t: t[:40], "not a SUMO configuration"),
    (lambda t: t.replace("configuration", "additional"), "its root is <additional>"),
    (lambda t: t.replace('<end value="60"/>', '<end value="soon"/>'), "end: not a number"),
])  # fmt: skip
def test_a_configuration_that_cannot_run_is_refused_in_one_line(user_folder, edit, needle):
    cfg = user_folder / "my.sumocfg"
    cfg.write_text(edit(cfg.read_text()))
    with pytest.raises(SumocfgError, match=r"my\.sumocfg") as err:
        read_sumocfg(cfg).number("end")
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_missing_configuration_is_refused(tmp_path):
    with pytest.raises(SumocfgError, match="no such SUMO configuration file"):
        read_sumocfg(tmp_path / "none.sumocfg")


def test_the_equipped_sets_are_nested_across_shares_and_near_the_share():
    ids = [f"veh{i}" for i in range(20000)]
    sets = {share: {v for v in ids if equipped(v, 7, share)} for share in (0.02, 0.05, 0.1)}
    assert sets[0.02] <= sets[0.05] <= sets[0.1]
    for share, chosen in sets.items():  # binomial: 4 standard deviations
        sd = (share * (1 - share) / len(ids)) ** 0.5
        assert abs(len(chosen) / len(ids) - share) < 4 * sd
    assert {v for v in ids if equipped(v, 8, 0.05)} != sets[0.05]  # another seed, other cars
    assert not any(equipped(v, 7, 0.0) for v in ids)
