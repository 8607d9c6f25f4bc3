"""Open-road networks: a straight multi-lane highway with an on-ramp.

The highway is written as plain XML and built with netconvert. Its on-ramp joins the
main road at ``ramp_at_m``; netconvert's ramp support (``--ramps.guess``) adds an
acceleration lane of ``accel_lane_m`` to the main road after the merge, where merging
cars change lanes (LC2013). Edges: ``in`` (start to the merge), ``out`` (merge to end,
its first ``accel_lane_m`` with one more lane after netconvert's split) and ``ramp``.
"""

from __future__ import annotations

import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import sumolib

MAIN_EDGES = ("in", "out")
RAMP_EDGE = "ramp"


@dataclass(frozen=True)
class HighwayNetwork:
    """A built highway: net file, main-road length, lanes and the edge ids."""

    net_file: Path
    length_m: float
    lanes: int
    ramp_at_m: float
    main_route: tuple[str, ...]
    ramp_route: tuple[str, ...]


def netconvert(args: list[str]) -> None:
    """Run SUMO's netconvert; ``RuntimeError`` with its first error line if it fails."""
    cmd = [sumolib.checkBinary("netconvert"), "--no-warnings", "true", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or ["no message"]
        first_error = next((x for x in lines if x.startswith("Error:")), lines[-1])
        raise RuntimeError(f"netconvert failed: {first_error.removeprefix('Error: ')}")


def build_highway(
    out_dir: str | Path,
    length_m: float = 5000.0,
    lanes: int = 3,
    speed_limit_mps: float = 33.33,
    ramp_at_m: float = 2000.0,
    ramp_length_m: float = 300.0,
    ramp_speed_mps: float = 22.22,
    accel_lane_m: float = 250.0,
    lane_width_m: float = 3.5,
) -> HighwayNetwork:
    """Write ``out_dir/highway.net.xml`` and return the checked network.

    Raises
    ------
    ValueError
        For impossible dimensions.
    RuntimeError
        If netconvert fails or the built network is not what was asked for.
    """
    if not 1 <= lanes <= 6 or length_m <= 0 or ramp_length_m <= 0:
        raise ValueError("lanes must be 1-6 and lengths positive")
    if not 0 < ramp_at_m < length_m - accel_lane_m:
        raise ValueError("the on-ramp and its acceleration lane must lie on the road")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net_file = out / "highway.net.xml"
    ramp_x0 = ramp_at_m - ramp_length_m * 0.96
    nodes = (
        "<nodes>\n"
        '  <node id="start" x="0" y="0"/>\n'
        f'  <node id="merge" x="{ramp_at_m}" y="0" type="priority"/>\n'
        f'  <node id="end" x="{length_m}" y="0"/>\n'
        f'  <node id="ramp_start" x="{ramp_x0:.3f}" y="{-0.28 * ramp_length_m:.3f}"/>\n'
        "</nodes>\n"
    )
    main = f'numLanes="{lanes}" speed="{speed_limit_mps}" width="{lane_width_m}" priority="3"'
    edges = (
        "<edges>\n"
        f'  <edge id="{MAIN_EDGES[0]}" from="start" to="merge" {main}/>\n'
        f'  <edge id="{MAIN_EDGES[1]}" from="merge" to="end" {main}/>\n'
        f'  <edge id="{RAMP_EDGE}" from="ramp_start" to="merge" numLanes="1" '
        f'speed="{ramp_speed_mps}" width="{lane_width_m}" priority="1"/>\n'
        "</edges>\n"
    )
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        nod, edg = Path(tmp) / "hw.nod.xml", Path(tmp) / "hw.edg.xml"
        nod.write_text(nodes, encoding="utf-8")
        edg.write_text(edges, encoding="utf-8")
        netconvert(
            [
                "--node-files",
                str(nod),
                "--edge-files",
                str(edg),
                "--output-file",
                str(net_file),
                "--no-turnarounds",
                "true",
                "--offset.disable-normalization",
                "true",
                "--ramps.guess",
                "true",
                "--ramps.ramp-length",
                str(accel_lane_m),
                "--ramps.max-ramp-speed",
                str(ramp_speed_mps + 0.1),
                "--ramps.min-highway-speed",
                str(min(speed_limit_mps, ramp_speed_mps + 1.0)),
            ]
        )
    return read_highway(net_file, lanes, ramp_at_m)


def _route_from(net: sumolib.net.Net, edge_id: str) -> tuple[str, ...]:
    """Follow the (single) successor chain of ``edge_id`` to the road's end."""
    route, edge = [edge_id], net.getEdge(edge_id)
    while True:
        nxt = [e for e in edge.getOutgoing() if not e.getID().startswith(":")]
        if not nxt:
            return tuple(route)
        edge = nxt[0]
        route.append(edge.getID())
        if len(route) > 20:
            raise RuntimeError("the highway does not end")


def read_highway(net_file: str | Path, lanes: int, ramp_at_m: float) -> HighwayNetwork:
    """Read and check a highway net file: main route, its length and the ramp's merge."""
    net = sumolib.net.readNet(str(net_file))
    main_route = _route_from(net, MAIN_EDGES[0])
    ramp_route = _route_from(net, RAMP_EDGE)
    if ramp_route[1:] != main_route[1:]:
        raise RuntimeError(f"{net_file}: the on-ramp does not join the main road")
    if net.getEdge(MAIN_EDGES[0]).getLaneNumber() != lanes:
        raise RuntimeError(f"{net_file}: the main road does not have {lanes} lanes")
    length = sum(net.getEdge(e).getLength() for e in main_route)
    return HighwayNetwork(Path(net_file), length, lanes, ramp_at_m, main_route, ramp_route)
