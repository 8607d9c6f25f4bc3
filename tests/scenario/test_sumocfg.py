"""A configuration read as SUMO reads it (SUMO itself reads it), SUMO's refusals in one line,
inputs hashed whatever option named them, outputs never outside the run, the tool's recording
its own; SUMO's own game configurations run as shipped (real SUMO)."""

from __future__ import annotations

import gzip
import json
import os
import re
import subprocess
from pathlib import Path

import pytest
import sumo
import sumolib

from hsc_cosim import api
from hsc_cosim.cli import main
from hsc_cosim.scenario.load import Override, load_scenario
from hsc_cosim.scenario.schema import ScenarioError
from hsc_cosim.scenario.sumo_files import SumocfgError
from hsc_cosim.scenario.sumocfg import input_digests, read_sumocfg
from tests.sumo.test_staging import _junction_folder, make_user_folder

pytestmark = pytest.mark.sumo
GAME = Path(sumo.SUMO_HOME) / "tools" / "game"  # the wheel's
DRIVES_CARS = (
    "A10KW",
    "corridor",
    "cross",
    "cross_demo",
    "fkk_in",
    "fokr_bs_demo",
    "grid6",
    "ramp",
    "square",
)
"""tools/game's configurations with cars. Not here: DRT, DRT2, DRT_demo (bus-class taxis and
persons, no car: refused, below), rail, rail_demo (trains), bs3d, bs3Dosm (``osg-view``, an
option this SUMO build does not have: SUMO refuses them, below)."""
SHORT = {"penetration": 0.1, "duration_s": 10.0}


@pytest.fixture
def user(tmp_path):
    return make_user_folder(tmp_path)


def _err(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _tree(folder: Path, skip: Path | None = None) -> set[str]:
    return {str(p) for p in folder.rglob("*") if skip is None or skip not in p.parents}


# ---- what SUMO writes and ships runs --------------------------------------------------------


@pytest.mark.parametrize("name", DRIVES_CARS)
def test_every_game_configuration_with_cars_runs_as_shipped(name, tmp_path):
    before = _tree(GAME)
    # 20 s: with an end at 10 s SUMO itself refuses corridor's flows ("ends before its begin")
    r = api.run(
        GAME / f"{name}.sumocfg", out=tmp_path / name, settings={**SHORT, "duration_s": 20.0}
    )
    info = r.run_info
    assert info["ended_by"] == "duration", info.get("error")
    assert info["vehicles_inserted"] > 0 and info["end_time_s"] == pytest.approx(
        info["scenario"]["begin_s"] + 20.0
    )
    assert _tree(GAME) == before  # their detectors wrote into the run, not the wheel


def test_game_configurations_without_cars_or_for_another_build_are_refused_with_the_reason():
    with pytest.raises(ScenarioError, match="no vehicle type is of classes passenger"):
        load_scenario(GAME / "DRT.sumocfg")
    with pytest.raises(
        ScenarioError, match="SUMO refuses it: No option with the name 'osg-view' exists"
    ):
        load_scenario(GAME / "bs3d.sumocfg")


def test_a_configuration_sumo_saved_itself_runs(user, tmp_path, capsys):
    saved = user / "saved.sumocfg"
    subprocess.run(
        [
            sumolib.checkBinary("sumo"),
            "-c",
            str(user / "my.sumocfg"),
            "--save-configuration",
            str(saved),
        ],
        check=True,
        capture_output=True,
    )
    assert "<sumoConfiguration" in saved.read_text()
    out = tmp_path / "run"
    assert (
        main(["run", str(saved), "--penetration", "0.1", "--duration", "5", "--out", str(out)]) == 0
    )
    assert json.loads((out / "run.json").read_text())["ended_by"] == "duration"


FORMS = {
    "root fooBar": lambda t: t.replace("<configuration>", "<fooBar>").replace(
        "</configuration>", "</fooBar>"
    ),
    "namespaced root": lambda t: t.replace(
        "<configuration>", '<s:configuration xmlns:s="urn:s">'
    ).replace("</configuration>", "</s:configuration>"),
    "default namespace": lambda t: t.replace(
        "<configuration>", '<configuration xmlns="http://sumo.dlr.de/xsd/sumoConfiguration.xsd">'
    ),
    "v=": lambda t: t.replace("value=", "v="),
    "net, routes": lambda t: t.replace("<net-file", "<net").replace("<route-files", "<routes"),
    "n, r, a": lambda t: (
        t.replace("<net-file", "<n")
        .replace("<route-files", "<r")
        .replace("<additional-files", "<a")
    ),
    "element text": lambda t: t.replace(
        '<net-file value="net/highway.net.xml"/>', "<net-file>net/highway.net.xml</net-file>"
    ),
    "deeper nesting": lambda t: t.replace("<input>", "<input><a><b>").replace(
        "</input>", "</b></a></input>"
    ),
    "flat": lambda t: t.replace("<input>", "").replace("</input>", ""),
}


@pytest.mark.parametrize("form", FORMS)
def test_the_forms_sumo_accepts_resolve_as_sumo_resolves_them(user, form):
    plain = read_sumocfg(user / "my.sumocfg")
    cfg = user / "form.sumocfg"
    cfg.write_text(FORMS[form]((user / "my.sumocfg").read_text()))
    other = read_sumocfg(cfg)
    assert other.inputs == plain.inputs
    assert other.number("end") == 60.0 and other.number("step-length") == 0.1


def test_sumo_times_and_a_begin_after_zero(user):
    text = (
        (user / "my.sumocfg")
        .read_text()
        .replace(
            '<begin value="0"/><end value="60"/>', '<begin value="0:0:10"/><end value="0:1:10"/>'
        )
    )
    (user / "hms.sumocfg").write_text(text)
    scn = load_scenario(user / "hms.sumocfg")
    assert scn.begin_s == 10.0 and scn.duration_s == 60.0


def test_gzipped_route_files_are_read(user):
    routes = user / "net" / "demand.rou.xml"
    (user / "net" / "demand.rou.xml.gz").write_bytes(gzip.compress(routes.read_bytes()))
    (user / "gz.sumocfg").write_text(
        (user / "my.sumocfg").read_text().replace("demand.rou.xml", "demand.rou.xml.gz")
    )
    scn = load_scenario(user / "gz.sumocfg", Override("equipped.types", ["equipped"], "t"))
    assert scn.equipped.types == ("equipped",)  # a vType of the gzipped file


# ---- overrides of a configuration's own values --------------------------------------------


def test_a_trucks_only_configuration_is_fixed_from_the_command_line(tmp_path, capsys):
    cfg = _junction_folder(
        tmp_path,
        '<vType id="lorry" vClass="truck"/><route id="r" '
        'edges="ab bc"/><flow id="f" type="lorry" route="r" begin="0" '
        'end="60" period="4"/>',
    )
    assert main(["run", str(cfg), "--out", str(tmp_path / "no")]) == 2
    assert "no vehicle type is of classes passenger" in _err(capsys)
    out = tmp_path / "yes"
    assert (
        main(
            [
                "run",
                str(cfg),
                "--set",
                "equipped.classes=[truck]",
                "--penetration",
                "1",
                "--duration",
                "30",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads((out / "run.json").read_text())["equipped_inserted"] > 0


def test_the_command_line_overrides_a_configurations_step_and_end(user):
    text = (user / "my.sumocfg").read_text().replace('<end value="60"/>', '<end value="200000"/>')
    (user / "long.sumocfg").write_text(text.replace('value="0.1"', 'value="2"'))
    with pytest.raises(ScenarioError, match=r"duration_s: .* \(\+1 more\)"):  # and the step
        load_scenario(user / "long.sumocfg")
    scn = load_scenario(
        user / "long.sumocfg",
        Override("step_length_s", 0.5, "--set"),
        Override("duration_s", 20.0, "--duration"),
    )
    assert scn.step_length_s == 0.5 and scn.duration_s == 20.0
    assert scn.substeps * scn.substep_s == pytest.approx(0.5)


def test_a_grid_of_steps_on_a_configuration(user):
    from hsc_cosim.studies.plan import check_grid

    scn = load_scenario(user / "my.sumocfg")
    check_grid(scn.model_dump(mode="json"), {"step_length_s": [0.5, 0.25]})


# ---- what a configuration is --------------------------------------------------------------


def test_a_fifo_or_a_folder_named_sumocfg_is_not_a_file(tmp_path, capsys):
    os.mkfifo(tmp_path / "pipe.sumocfg")
    (tmp_path / "dir.sumocfg").mkdir()
    for name in ("pipe.sumocfg", "dir.sumocfg"):
        assert main(["run", str(tmp_path / name), "--out", str(tmp_path / "r")]) == 2
        assert "not a regular file" in _err(capsys)
    assert not (tmp_path / "r").exists()


def test_a_configuration_by_its_content_or_any_case_of_its_name(user):
    text = (user / "my.sumocfg").read_text()
    for name in ("MY.SUMOCFG", "mine.cfg", "mine.xml"):
        (user / name).write_text(text)
        assert load_scenario(user / name).kind == "sumocfg"


def test_a_network_that_is_not_xml_is_refused_and_leaves_nothing(user, tmp_path, capfd):
    net = user / "net" / "highway.net.xml"
    good = net.read_text()
    net.write_text("not a network\n")
    out = tmp_path / "run"
    assert main(["run", str(user / "my.sumocfg"), "--out", str(out)]) == 2
    assert "highway.net.xml: not valid XML" in _err(capfd) and not out.exists()
    net.write_text(good[: len(good) // 2])  # begins as XML: SUMO finds the fault
    assert main(["run", str(user / "my.sumocfg"), "--out", str(out)]) == 2
    line = _err(capfd)  # SUMO's own lines are in it, not beside it
    assert "SUMO refuses it: " in line and f"In file '{net}' At line/column" in line
    assert not out.exists()


# ---- inputs -------------------------------------------------------------------------------


def test_every_file_sumo_reads_is_hashed_whatever_named_it(user):
    (user / "inner.add.xml").write_text('<additional><vType id="extra"/></additional>\n')
    (user / "det.add.xml").write_text(
        (user / "det.add.xml")
        .read_text()
        .replace("<additional>", '<additional><include href="inner.add.xml"/>')
    )
    text = (user / "my.sumocfg").read_text().replace("<route-files", "<routes")
    (user / "syn.sumocfg").write_text(text)
    digests = input_digests(read_sumocfg(user / "syn.sumocfg"))
    assert str(user / "net" / "demand.rou.xml") in digests
    assert str(user / "inner.add.xml") in digests
    before = digests[str(user / "inner.add.xml")]
    (user / "inner.add.xml").write_text('<additional><vType id="other"/></additional>\n')
    assert input_digests(read_sumocfg(user / "syn.sumocfg"))[str(user / "inner.add.xml")] != before


# ---- bounded, screened ----------------------------------------------------------------------


def test_a_huge_configuration_is_refused_before_it_is_parsed(user, capsys):
    from hsc_cosim.scenario.sumocfg import MAX_SUMOCFG_BYTES

    text = (user / "my.sumocfg").read_text()
    big = user / "big.sumocfg"
    big.write_text(text.replace("<input>", "<input><!--" + "x" * MAX_SUMOCFG_BYTES + "-->"))
    assert main(["run", str(big)]) == 2
    assert f"larger than {MAX_SUMOCFG_BYTES} bytes" in _err(capsys)
    near = user / "near.sumocfg"  # just below the bound: read as SUMO reads it
    near.write_text(
        text.replace("<input>", "<input><!--" + "x" * (MAX_SUMOCFG_BYTES - 1000) + "-->")
    )
    assert read_sumocfg(near).number("end") == 60.0


def test_runaway_entities_and_external_entities_are_refused(user, tmp_path):
    laughs = "".join(f'<!ENTITY l{i} "{f"&l{i - 1};" * 10}">' for i in range(1, 9))
    (user / "laughs.sumocfg").write_text(
        f'<!DOCTYPE c [<!ENTITY l0 "lol">{laughs}]>'
        '<configuration><net-file value="&l8;"/></configuration>'
    )
    with pytest.raises(SumocfgError, match="entities expand"):
        read_sumocfg(user / "laughs.sumocfg")
    secret = tmp_path / "secret.txt"
    secret.write_text("net/highway.net.xml")
    (user / "xxe.sumocfg").write_text(
        f'<!DOCTYPE c [<!ENTITY x SYSTEM "{secret}">]>'
        '<configuration><net-file value="&x;"/></configuration>'
    )
    with pytest.raises(SumocfgError, match="external entity 'x'"):
        read_sumocfg(user / "xxe.sumocfg")
    (user / "det.add.xml").write_text(
        f'<!DOCTYPE a [<!ENTITY x SYSTEM "{secret}">]><additional>&x;</additional>'
    )
    with pytest.raises(SumocfgError, match="external entity"):
        read_sumocfg(user / "my.sumocfg")


# ---- outputs: never outside the run, never colliding ----------------------------------------


def test_outputs_stay_in_the_run_and_never_collide(tmp_path):
    base = tmp_path / "work"
    user = make_user_folder(base)
    lane = re.search(r'lane="([^"]+)"', (user / "det.add.xml").read_text()).group(1)
    for k in ("a", "b"):  # two additional files of one name outside the cfg's folder
        (base / k).mkdir()
        (base / k / "det.add.xml").write_text(
            f'<additional><inductionLoop id="{k}" lane="{lane}" pos="{60 + len(k)}" period="30" '
            f'file="../../../{k}-escape.xml"/><edgeData id="e{k}" file="{base / "abs.xml"}"/>'
            "</additional>\n"
        )
    absolute = base / "abs-net.xml"
    text = (
        (user / "my.sumocfg")
        .read_text()
        .replace(
            '<additional-files value="det.add.xml"/>',
            f'<additional value="det.add.xml,{base / "a" / "det.add.xml"},../b/det.add.xml"/>',
        )
    )
    text = text.replace(
        "<output>",
        f'<output><netstate-dump value="{absolute}"/>'
        '<summary-output value="x/out.xml"/><queue-output value="y/out.xml"/>'
        f'<device.rerouting.output value="{base / "rr.xml"}"/>',
    )
    (user / "my.sumocfg").write_text(text)
    before = _tree(tmp_path)
    out = tmp_path / "work" / "mine" / "run"
    r = api.run(user / "my.sumocfg", out=out, settings={**SHORT, "duration_s": 40.0})
    assert r.run_info["ended_by"] == "duration", r.run_info.get("error")
    assert _tree(tmp_path, skip=out) - {str(out)} == before  # nothing outside the run
    red = r.run_info["sumocfg"]["redirected"]
    assert red["summary-output"] != red["queue-output"]  # x/out.xml and y/out.xml
    assert red["netstate-dump"] == "sumo/outputs/abs-net.xml"
    targets = [v for k, v in red.items() if "inductionLoop" in k]
    assert len(targets) == 3 and len(set(targets)) == 3
    edge = {v for k, v in red.items() if "edgeData" in k}
    assert edge == {"sumo/outputs/abs.xml"}  # one original file: one file, as SUMO writes it
    for target in {*targets, red["summary-output"], red["queue-output"]}:
        assert (out / target).is_file(), target


def test_an_included_file_and_a_mesoscopic_run(user, tmp_path, capsys):
    det = user / "det.add.xml"
    (user / "sub").mkdir()
    (user / "sub" / "inner.add.xml").write_text(
        det.read_text().replace('id="d0"', 'id="d1"').replace("det_out.xml", "inner_out.xml")
    )
    det.write_text(
        det.read_text().replace("<additional>", '<additional><include href="sub/inner.add.xml"/>')
    )
    (user / "edges.txt").write_text("in\n")
    cfg = user / "my.sumocfg"
    cfg.write_text(
        cfg.read_text().replace(
            "<output>", '<output><fcd-output.filter-edges.input-file value="edges.txt"/>'
        )
    )
    out = tmp_path / "run"
    r = api.run(cfg, out=out, settings=SHORT)
    info = r.run_info
    assert info["ended_by"] == "duration", info.get("error")
    assert (out / "sumo" / "outputs" / "inner_out.xml").is_file()
    assert "fcd-output.filter-edges.input-file" in info["sumocfg"]["overridden"]
    assert not (user / "sub" / "inner_out.xml").exists()
    cfg.write_text(cfg.read_text().replace("<output>", '<output><mesosim value="true"/>'))
    assert main(["run", str(cfg), "--out", str(tmp_path / "meso")]) == 2
    assert "mesosim: cannot be honoured" in _err(capsys)


# ---- the tool's recording is its own ---------------------------------------------------------


def test_options_that_would_change_the_recording_are_overridden_and_listed(tmp_path):
    user = make_user_folder(tmp_path)
    settings = {"penetration": 0.2, "duration_s": 30.0, "metrics.warmup_s": 10.0, "seed": 7}
    plain = api.run(user / "my.sumocfg", out=tmp_path / "plain", settings=settings)
    cfg = user / "my.sumocfg"
    cfg.write_text(
        cfg.read_text().replace(
            "<output>",
            (
                '<output><device.fcd.probability value="0.3"/><device.fcd.period value="10"/>'
                '<emissions.volumetric-fuel value="true"/><random value="true"/>'
            ),
        )
    )
    own = api.run(cfg, out=tmp_path / "own", settings=settings)
    assert set(own.run_info["sumocfg"]["overridden"]) == {
        "device.fcd.probability",
        "device.fcd.period",
        "emissions.volumetric-fuel",
        "random",
    }
    assert own.run_info["trajectory_rows"] == plain.run_info["trajectory_rows"]
    for key in ("vehicles", "fuel_ml_per_km", "speed_std_mps", "flow_veh_per_h"):
        assert own.metrics[key] == plain.metrics[key], key


def test_a_warm_up_between_two_steps_still_measures(user, tmp_path):
    r = api.run(
        user / "my.sumocfg",
        out=tmp_path / "r",
        settings={"step_length_s": 0.3, "duration_s": 45.0, "metrics.warmup_s": 10.0},
    )
    assert r.metrics["flow_veh_per_h"] and r.metrics["fuel_ml_per_km"] > 0
    assert r.run_info["edge_output_begin_s"] == pytest.approx(10.2)  # the first step after


def test_trajectories_in_the_format_asked_and_help_names_sumocfg(user, tmp_path, capsys):
    out = tmp_path / "csv"
    assert (
        main(
            [
                "run",
                str(user / "my.sumocfg"),
                "--format",
                "csv",
                "--duration",
                "20",
                "--set",
                "metrics.warmup_s=5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "trajectories.csv").is_file() and not (out / "trajectories.parquet").exists()
    assert json.loads((out / "metrics.json").read_text())["speed_std_mps"] > 0
    for command in ("run", "study"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert ".sumocfg" in capsys.readouterr().out


# ---- defaults -------------------------------------------------------------------------------


def test_a_bare_configuration_gets_the_controller_net_osm_writes(user):
    from hsc_cosim.scenario.load import validate_scenario

    osm = (Path(__file__).resolve().parents[2] / "sumo_net" / "osm.py").read_text()
    assert "controller: {kind: pi_saturation}" in osm
    assert load_scenario(user / "my.sumocfg").controller.kind == "pi_saturation"
    yaml_cfg = validate_scenario({"kind": "sumocfg", "sumocfg": str(user / "my.sumocfg")})
    assert yaml_cfg.controller.kind == "pi_saturation"


# ---- what held ------------------------------------------------------------------------------


def test_spaces_unicode_another_folder_and_latin1(tmp_path, monkeypatch):
    user = make_user_folder(tmp_path / "my folder ü")
    det = user / "det.add.xml"
    text = det.read_text().replace('id="d0"', 'id="détecteur"')
    det.write_bytes(
        ('<?xml version="1.0" encoding="ISO-8859-1"?>\n<!-- ë -->\n' + text).encode("latin-1")
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    r = api.run(user / "my.sumocfg", out=tmp_path / "run ü", settings=SHORT)
    assert r.run_info["ended_by"] == "duration", r.run_info.get("error")
    assert 'id="détecteur"' in (tmp_path / "run ü" / "sumo" / "inputs" / "det.add.xml").read_text()
    assert (tmp_path / "run ü" / "sumo" / "outputs" / "det_out.xml").is_file()
    assert not list(elsewhere.iterdir())


def test_every_file_option_of_this_sumo_is_classified(tmp_path):
    """Each option SUMO types ``FILE`` is an input, an output, a configuration's own or
    the GUI's: a SUMO with a new one fails here."""
    import xml.etree.ElementTree as ET

    from hsc_cosim.scenario.sumo_options import (
        INPUT_OPTIONS,
        META_OPTIONS,
        OUTPUT_OPTIONS,
        OVERRIDDEN_OPTIONS,
    )

    subprocess.run(
        [sumolib.checkBinary("sumo"), "--save-template", str(tmp_path / "t.xml")],
        check=True,
        capture_output=True,
    )
    known = {*INPUT_OPTIONS, *OUTPUT_OPTIONS, *META_OPTIONS, *OVERRIDDEN_OPTIONS}
    for section in ET.parse(tmp_path / "t.xml").getroot():
        for el in section:
            if el.get("type") == "FILE" and section.tag != "gui_only":
                assert el.tag in known, el.tag


def test_the_yaml_route_and_the_step_listener_take_what_sumo_writes(user, tmp_path):
    import libsumo

    from hsc_cosim.session.listener import EquippedCars

    saved = user / "saved.sumocfg"
    subprocess.run(
        [
            sumolib.checkBinary("sumo"),
            "-c",
            str(user / "my.sumocfg"),
            "--save-configuration",
            str(saved),
        ],
        check=True,
        capture_output=True,
    )
    (user / "mine.yaml").write_text("kind: sumocfg\nsumocfg: saved.sumocfg\npenetration: 0.5\n")
    assert load_scenario(user / "mine.yaml").sumocfg == str(saved)
    libsumo.start(["sumo", "-c", str(saved), "--no-step-log", "true"])
    try:
        cars = EquippedCars(saved, tmp_path / "script", {"penetration": 0.5})
        listener = libsumo.addStepListener(cars)
        for _ in range(50):
            libsumo.simulationStep()
        cars.close()
        libsumo.removeStepListener(listener)  # libsumo keeps it for the next simulation
    finally:
        libsumo.close()
    info = json.loads((tmp_path / "script" / "run.json").read_text())
    assert info["ended_by"] == "script_end" and info["equipped_inserted"] > 0
