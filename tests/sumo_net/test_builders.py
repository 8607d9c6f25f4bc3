"""Network builders: lengths, lanes and connectivity of the ring, the highway and OSM imports."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import sumolib
from hsc_cosim.sumo_net.highway import MAIN_EDGES, RAMP_EDGE, build_highway
from hsc_cosim.sumo_net.osm import build_osm
from hsc_cosim.sumo_net.ring import EDGE_IDS, build_ring

pytestmark = pytest.mark.sumo

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("lanes", [1, 2, 3, 4])
def test_multi_lane_ring(tmp_path, lanes):
    ring = build_ring(tmp_path, 42.0, lanes)
    assert ring.lanes == lanes
    assert ring.length_m == pytest.approx(2 * math.pi * 42.0, rel=1e-3)
    net = sumolib.net.readNet(str(ring.net_file))
    for edge_id in EDGE_IDS:
        edge = net.getEdge(edge_id)
        assert edge.getLaneNumber() == lanes
        for lane in edge.getLanes():  # every lane continues on the next half circle
            targets = {c.getToLane().getEdge().getID() for c in lane.getOutgoing()}
            assert targets == {EDGE_IDS[1 - EDGE_IDS.index(edge_id)]}


def test_highway_with_on_ramp(tmp_path):
    hw = build_highway(tmp_path, length_m=3000.0, lanes=3, ramp_at_m=1000.0, accel_lane_m=200.0)
    net = sumolib.net.readNet(str(hw.net_file))
    assert hw.main_route[0] == MAIN_EDGES[0] and hw.main_route[-1] == MAIN_EDGES[1]
    assert hw.ramp_route[0] == RAMP_EDGE and hw.ramp_route[1:] == hw.main_route[1:]
    assert hw.length_m == pytest.approx(3000.0, abs=25.0)  # junction lanes not counted
    lanes = [net.getEdge(e).getLaneNumber() for e in hw.main_route]
    assert lanes == [3, 4, 3]  # netconvert's acceleration lane after the merge
    accel = net.getEdge(hw.main_route[1])
    assert accel.getLength() == pytest.approx(200.0, abs=10.0)
    ramp_lane = net.getEdge(RAMP_EDGE).getLane(0)
    assert {c.getToLane().getEdge().getID() for c in ramp_lane.getOutgoing()} == {accel.getID()}
    with pytest.raises(ValueError):
        build_highway(tmp_path, length_m=1000.0, ramp_at_m=900.0)


def test_osm_import_offline(tmp_path):
    net = build_osm(DATA / "tiny.osm", tmp_path)
    assert net.edges == 4 and 2500 < net.length_m < 3500
    sumo = sumolib.net.readNet(str(net.net_file))
    motorway = [e for e in sumo.getEdges() if e.getType() == "highway.motorway"]
    assert motorway and all(e.getLaneNumber() == 2 for e in motorway)
    with pytest.raises(ValueError, match="no such"):
        build_osm(tmp_path / "missing.osm", tmp_path)


def test_net_cli(tmp_path):
    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "hsc_cosim.cli", "net", *args],
            capture_output=True,
            text=True,
            check=False,
        )

    hw = cli("highway", "--length", "2000", "--ramp-at", "800", "--out", str(tmp_path / "hw"))
    assert hw.returncode == 0 and "3 lanes" in hw.stdout
    osm = cli("osm", str(DATA / "tiny.osm"), "--out", str(tmp_path / "osm"))
    assert osm.returncode == 0 and "4 edges" in osm.stdout
    bad = cli("ring", "--lanes", "7")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert (
        cli(
            "highway", "--length", "2000", "--ramp-at", "800", "--out", str(tmp_path / "hw")
        ).returncode
        == 2
    )  # exists: refused
    assert (
        cli(
            "highway",
            "--length",
            "2000",
            "--ramp-at",
            "800",
            "--out",
            str(tmp_path / "hw"),
            "--force",
        ).returncode
        == 0
    )
    junk = tmp_path / "junk.osm"
    junk.write_bytes(b"\x00\x01 not a map")
    for args, needle in (
        (("ring", "--speed-limit", "nan"), "--speed-limit: Input should be a finite number"),
        (("highway", "--length", "1e9"), "--length: Input should be less"),
        (("osm", str(junk), "--out", str(tmp_path / "j")), "junk.osm: not an OpenStreetMap file"),
    ):
        proc = cli(*args)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
    assert not (tmp_path / "j").exists()  # a refused import leaves no empty directory


def test_long_ring_of_many_edges(tmp_path):
    ring = build_ring(tmp_path, 2000.0, 2, 30.0, 3.5, arc_points=16, edges=7)
    assert ring.edge_ids == tuple(f"arc{i}" for i in range(7))
    assert ring.length_m == pytest.approx(2 * math.pi * 2000.0, rel=1e-3)
    net = sumolib.net.readNet(str(ring.net_file))
    for i, edge_id in enumerate(ring.edge_ids):
        for lane in net.getEdge(edge_id).getLanes():  # every lane continues on the next arc
            targets = {c.getToLane().getEdge().getID() for c in lane.getOutgoing()}
            assert targets == {ring.edge_ids[(i + 1) % 7]}
    for ring_m in (0.0, 1234.5, ring.length_m - 1.0):
        edge, pos = ring.road_position(ring_m)
        assert ring.road_offsets_m[edge] + pos == pytest.approx(ring_m, abs=0.02)
    routes = ring.route_lines(3)
    assert len(routes) == 7 and 'edges="arc3 arc4 arc5 arc6 arc0 arc1 arc2" repeat="3"' in routes[3]


def test_osm_to_a_study_in_one_step(tmp_path, capsys):
    from hsc_cosim.cli import main

    out = tmp_path / "osm"
    args = [
        "net",
        "osm",
        str(DATA / "tiny.osm"),
        "--out",
        str(out),
        "--end",
        "300",
        "--period",
        "4",
    ]
    assert main(args) == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "tiny.net.xml",
        "tiny.rou.xml",
        "tiny.sumocfg",
        "tiny.yaml",
        "tiny.demand.json",
    } <= names
    demand = json.loads((out / "tiny.demand.json").read_text())
    assert demand["tool"] == "randomTrips.py" and "--seed" in demand["options"]
    scenario = (out / "tiny.yaml").read_text()
    assert "warmup_s: 75.0," in scenario  # a quarter of 300 s: the window is never empty
    routes = (out / "tiny.rou.xml").read_bytes()
    assert main([*args, "--force"]) == 0 and (out / "tiny.rou.xml").read_bytes() == routes
    assert main([*args, "--force", "--seed", "2"]) == 0
    assert (out / "tiny.rou.xml").read_bytes() != routes  # another seed, other trips
    capsys.readouterr()
    assert main(args) == 2  # the files exist: refused
    assert "exists; use --force" in capsys.readouterr().err
    run = tmp_path / "run"
    assert (
        main(
            [
                "run",
                str(out / "tiny.yaml"),
                "--penetration",
                "0.5",
                "--out",
                str(run),
                "--set",
                "metrics.warmup_s=30",
            ]
        )
        == 0
    )
    info = json.loads((run / "run.json").read_text())
    assert info["kind"] == "sumocfg" and info["equipped_seated"] > 0
    assert info["route_offsets_m"] and info["ended_by"] == "duration"
    m = json.loads((run / "metrics.json").read_text())
    assert m["flow_veh_per_h"] > 0 and m["collisions"] == 0


@pytest.mark.parametrize(
    "flag, value",
    [("--period", "0"), ("--end", "nan"), ("--fringe-factor", "0.5"), ("--seed", "-1")],
)
def test_osm_demand_flags_are_checked(tmp_path, capsys, flag, value):
    from hsc_cosim.cli import main

    out = tmp_path / "osm"
    assert main(["net", "osm", str(DATA / "tiny.osm"), "--out", str(out), flag, value]) == 2
    assert flag in capsys.readouterr().err and not out.exists()
