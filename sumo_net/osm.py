"""OpenStreetMap to a study in one step: a network, random demand, a ``.sumocfg`` and a
scenario file.

:func:`build_osm` converts a local ``.osm`` (or ``.osm.gz``) file offline with
netconvert's OSM import (car roads, ramps, roundabouts and junction clusters guessed as
SUMO's OSM guide recommends). :func:`write_demand` draws trips with SUMO's own
``randomTrips.py`` (seeded; its command line recorded) and routes them with duarouter;
:func:`write_osm_scenario` writes the configuration and a ``kind: sumocfg`` scenario
that ``hsc-cosim run`` and ``study`` take as they are.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import sumolib
from hsc_cosim.sumo_net.highway import netconvert


@dataclass(frozen=True)
class OsmNetwork:
    """An imported OpenStreetMap network: net file, edge count and drivable length."""

    net_file: Path
    edges: int
    length_m: float


def build_osm(osm_file: str | Path, out_dir: str | Path) -> OsmNetwork:
    """Convert a local ``.osm`` file (offline) with netconvert's OSM import.

    Car roads only, ramps and junction clusters guessed as SUMO's OSM guide recommends.
    """
    osm_file = Path(osm_file)
    if not osm_file.is_file():
        raise ValueError(f"{osm_file}: no such OpenStreetMap file")
    out = Path(out_dir)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    net_file = out / f"{osm_file.name.split('.')[0]}.net.xml"
    try:
        _import_osm(osm_file, net_file)
    except RuntimeError as err:  # the file is not a map netconvert can read
        if made and not any(out.iterdir()):
            out.rmdir()
        raise ValueError(
            f"{osm_file}: not an OpenStreetMap file netconvert can import ({err})"
        ) from None
    without_header(net_file)
    net = sumolib.net.readNet(str(net_file))
    edges = [e for e in net.getEdges() if not e.getID().startswith(":")]
    if not edges:
        raise ValueError(f"{osm_file}: no drivable road in the file")
    return OsmNetwork(net_file, len(edges), sum(e.getLength() for e in edges))


def _import_osm(osm_file: Path, net_file: Path) -> None:
    netconvert(
        [
            "--osm-files",
            str(osm_file),
            "--output-file",
            str(net_file),
            "--keep-edges.by-vclass",
            "passenger",
            "--ramps.guess",
            "true",
            "--junctions.join",
            "true",
            "--roundabouts.guess",
            "true",
            "--geometry.remove",
            "true",
        ]
    )


GENERATED = re.compile(r"<!-- generated on .*?-->\s*", re.DOTALL)


def without_header(path: Path) -> None:
    """Drop the comments SUMO's tools head their files with (the time they ran, their
    options): the same input and seed then give the same bytes."""
    path.write_text(GENERATED.sub("", path.read_text(encoding="utf-8")), encoding="utf-8")


@dataclass(frozen=True)
class Demand:
    """Random demand of a network: its route file, the trips drawn and how."""

    route_file: Path
    vehicles: int
    longest_route: tuple[str, ...]
    options: list[str]


def write_demand(
    net_file: Path, route_file: Path, seed: int, period_s: float, end_s: float, fringe_factor: float
) -> Demand:
    """Passenger-car trips from 0 to ``end_s``, one every ``period_s`` on average, from
    and to edges drawn by SUMO's ``randomTrips.py`` (``--seed``; edges on the network's
    fringe ``fringe_factor`` times as likely: through traffic), routed with duarouter
    (``--validate``: only trips with a route). Returns the route file, the vehicle count,
    the longest route (the time-space figure's) and randomTrips' options."""
    from sumo import SUMO_HOME

    script = Path(SUMO_HOME) / "tools" / "randomTrips.py"
    trips = route_file.with_name(route_file.name.replace(".rou.xml", ".trips.xml"))
    options = [
        "-n",
        net_file.name,
        "-o",
        trips.name,
        "-r",
        route_file.name,
        "--seed",
        str(seed),
        "--begin",
        "0",
        "--end",
        repr(float(end_s)),
        "--period",
        repr(float(period_s)),
        "--fringe-factor",
        repr(float(fringe_factor)),
        "--vehicle-class",
        "passenger",
        "--validate",
        "--remove-loops",
        "--min-distance",
        "300",
        "--trip-attributes",
        'departLane="best" departSpeed="max"',
    ]
    proc = subprocess.run(
        [sys.executable, str(script), *options],
        cwd=route_file.parent,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0 or not route_file.exists():
        last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        raise ValueError(f"{net_file.name}: randomTrips.py could not draw demand ({last})")
    for leftover in (
        trips,
        route_file.with_name(route_file.name.replace(".rou.xml", ".rou.alt.xml")),
    ):
        leftover.unlink(missing_ok=True)
    without_header(route_file)
    net = sumolib.net.readNet(str(net_file))

    def length_m(edges: tuple[str, ...]) -> float:
        return sum(net.getEdge(e).getLength() for e in edges)

    n, longest, longest_m = 0, (), 0.0
    for _, el in ET.iterparse(route_file):
        if el.tag == "vehicle":
            n += 1
            edges = tuple(el.find("route").get("edges").split())
            m = length_m(edges)
            if m > longest_m:
                longest, longest_m = edges, m
            el.clear()
    if not n:
        raise ValueError(f"{net_file.name}: randomTrips.py found no route on the network")
    return Demand(route_file, n, longest, options)


def write_osm_scenario(
    net: OsmNetwork, demand: Demand, end_s: float, step_length_s: float = 0.5
) -> tuple[Path, Path]:
    """The ``.sumocfg`` of ``net`` and ``demand`` (0 to ``end_s``, ``step_length_s``) and a
    scenario file beside it: automated cars with the PI with saturation at 5 %, the
    time-space figure along the demand's longest route, a warm-up of 300 s or a quarter
    of the session if that is shorter (the metrics' window is never empty). Returns
    both paths."""
    stem = net.net_file.name.removesuffix(".net.xml")
    folder = net.net_file.parent
    cfg = folder / f"{stem}.sumocfg"
    cfg.write_text(
        "<configuration>\n"
        f'  <input><net-file value="{net.net_file.name}"/>'
        f'<route-files value="{demand.route_file.name}"/></input>\n'
        f'  <time><begin value="0"/><end value="{end_s!r}"/>'
        f'<step-length value="{step_length_s!r}"/></time>\n'
        "</configuration>\n",
        encoding="utf-8",
    )
    (folder / f"{stem}.demand.json").write_text(
        json.dumps(
            {
                "tool": "randomTrips.py",
                "cwd": ".",
                "options": demand.options,
                "vehicles": demand.vehicles,
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    scenario = folder / f"{stem}.yaml"
    warmup_s = min(300.0, round(end_s / 4.0, 1))  # the road fills; the rest is measured
    route = json.dumps(list(demand.longest_route))  # quoted: an edge id may read as a number
    scenario.write_text(
        f"# {stem}: imported from OpenStreetMap by hsc-cosim net osm; demand by SUMO's\n"
        f"# randomTrips.py ({stem}.demand.json). Run: hsc-cosim study {scenario.name}\n"
        "#   --penetrations 0,0.02,0.05,0.1 --traffic-seeds 1-5\n"
        "kind: sumocfg\n"
        f"name: {stem}\n"
        f"sumocfg: {cfg.name}\n"
        "penetration: 0.05\n"
        "condition: automated\n"
        "controller: {kind: pi_saturation}\n"
        f"metrics: {{warmup_s: {warmup_s!r}, route: {route}}}\n",
        encoding="utf-8",
    )
    return cfg, scenario
