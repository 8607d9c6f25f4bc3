"""A circular road built with netconvert from plain XML (paper section III: R = 42 m).

Nodes on the circle and arc edges between them whose shapes are polylines on the
circle: two half circles (``right``, ``left``) by default, or ``edges`` arcs
(``arc0`` ...) for a long ring (SUMO's step costs grow with the length of a lane: on
a 95 km three-lane ring with 10,000 cars, 64 edges step three times faster than two).
``spreadType="center"`` puts the road's centreline on the circle (the default ``right``
shifts a one-lane road outwards by half a lane, making the loop about 10 m too long).
The driven loop length is the sum of all lane lengths of lane 0, internal junction
lanes included, and is checked to be within 0.1 % of 2 pi R.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import itertools
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import sumolib

RING_TOLERANCE = 1e-3
NETCONVERT = f"eclipse-sumo {importlib.metadata.version('eclipse-sumo')}"  # keys the cache
EDGE_IDS = ("right", "left")


@dataclass(frozen=True)
class RingNetwork:
    """A built ring: its net file, loop length, its edges in driving order and the ring
    coordinate of each road (junction lanes too)."""

    net_file: Path
    radius_m: float
    lanes: int
    length_m: float
    road_offsets_m: dict[str, float]
    edge_ids: tuple[str, ...] = EDGE_IDS
    edge_lengths_m: tuple[float, ...] = ()
    shape_s_m: tuple[float, ...] = ()
    """Ring coordinate of every vertex of lane 0's shapes along the loop (junctions too)."""
    shape_xy_m: tuple[tuple[float, float], ...] = ()
    """The vertices' network coordinates: SUMO's lane geometry (chords, not the circle)."""

    def xy(self, ring_m):
        """Network coordinates ``(x, y)`` of ring coordinates ``ring_m`` (arrays): where
        SUMO puts a car at that lane position, on lane 0's polyline, each lane's
        shape scaled to its length as SUMO does."""
        import numpy as np

        s = np.asarray(self.shape_s_m)
        xy = np.asarray(self.shape_xy_m)
        r = np.asarray(ring_m) % self.length_m
        return np.interp(r, s, xy[:, 0]), np.interp(r, s, xy[:, 1])

    def road_position(self, ring_m: float) -> tuple[str, float]:
        """Edge and lane position of ring coordinate ``ring_m`` on a normal edge (a point
        on a junction is moved back onto the end of the edge before it, 1 cm short)."""
        ring_m %= self.length_m
        offsets = [self.road_offsets_m[e] for e in self.edge_ids]
        i = max(k for k, off in enumerate(offsets) if off <= ring_m)
        return self.edge_ids[i], min(ring_m - offsets[i], self.edge_lengths_m[i] - 0.01)

    def route_lines(self, laps: int) -> list[str]:
        """Route elements ``from_<edge>``: from each edge round the ring, ``laps`` times."""
        n, ids = len(self.edge_ids), self.edge_ids
        return [
            f'  <route id="from_{e}" edges="{" ".join(ids[(k + j) % n] for j in range(n))}" '
            f'repeat="{laps}"/>\n'
            for k, e in enumerate(ids)
        ]


def edge_ids(edges: int) -> tuple[str, ...]:
    """The ids of a ring of ``edges`` arcs (two: the half circles ``right``, ``left``)."""
    return EDGE_IDS if edges == 2 else tuple(f"arc{i}" for i in range(edges))


def ring_pose(ring_m, radius_m: float):
    """``(x, y, yaw)`` of ring coordinates ``ring_m`` (arrays or floats): the ring is
    centred on the origin, starts at its bottom ``(0, -R)`` and runs counter-clockwise;
    ``yaw`` is the direction of travel, counter-clockwise from the x axis [rad]."""
    import numpy as np

    a = np.asarray(ring_m) / radius_m - math.pi / 2
    return radius_m * np.cos(a), radius_m * np.sin(a), (a + math.pi / 2) % (2 * math.pi)


def _xy(radius_m: float, a: float) -> tuple[str, str]:
    """A node's coordinates: the two half circles' nodes as written before (0, -R), (0, R)."""
    x, y = radius_m * math.cos(a), radius_m * math.sin(a)
    if abs(x) < 1e-9 * radius_m:  # the default ring's bottom and top nodes, exactly
        return "0", repr(float(math.copysign(radius_m, y)))
    return f"{x:.4f}", f"{y:.4f}"


def _arc(radius_m: float, a0: float, a1: float, n: int) -> str:
    pts = (a0 + (a1 - a0) * i / n for i in range(n + 1))
    return " ".join(f"{radius_m * math.cos(a):.4f},{radius_m * math.sin(a):.4f}" for a in pts)


def build_ring(
    out_dir: str | Path,
    radius_m: float = 42.0,
    lanes: int = 1,
    speed_limit_mps: float = 7.0,
    lane_width_m: float = 3.2,
    arc_points: int = 64,
    edges: int = 2,
) -> RingNetwork:
    """Write ``out_dir/ring.net.xml`` with netconvert and return the checked network.

    ``edges`` arcs of ``arc_points`` segments each make the circle.

    A network built before with the same parameters and SUMO version is copied from the
    cache (:func:`cache_dir`) instead: netconvert's output is deterministic, and the
    copy is checked like a new build.

    Raises
    ------
    RuntimeError
        If netconvert fails or the loop length is not within 0.1 % of ``2 pi R``.
    """
    if radius_m <= 0 or lanes < 1 or edges < 2:
        raise ValueError("radius_m must be positive, lanes at least 1 and edges at least 2")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net_file = out / "ring.net.xml"
    key = f"{radius_m!r} {lanes} {speed_limit_mps!r} {lane_width_m!r} {arc_points} {NETCONVERT}"
    if edges != 2:
        key += f" edges {edges}"
    cached = cache_dir() / f"ring-{hashlib.sha256(key.encode()).hexdigest()[:20]}.net.xml"
    if cached.is_file():  # the same network was built before: netconvert is deterministic
        try:
            shutil.copyfile(cached, net_file)
            return _checked(net_file, radius_m, edges)
        except Exception:  # a damaged cache entry: build afresh below
            cached.unlink(missing_ok=True)
    _netconvert_ring(net_file, radius_m, lanes, speed_limit_mps, lane_width_m, arc_points, edges)
    ring = _checked(net_file, radius_m, edges)
    with contextlib.suppress(OSError):  # a cache that cannot be written only costs time
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_name(f".{cached.name}.{os.getpid()}.tmp")
        shutil.copyfile(net_file, tmp)
        os.replace(tmp, cached)
    return ring


def cache_dir() -> Path:
    """Where built networks are kept: ``$HSC_COSIM_CACHE``, else ``~/.cache/hsc-cosim``."""
    env = os.environ.get("HSC_COSIM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hsc-cosim"


def _checked(net_file: Path, radius_m: float, edges: int = 2) -> RingNetwork:
    ring = read_ring(net_file, radius_m, edges)
    error = abs(ring.length_m - 2 * math.pi * radius_m) / (2 * math.pi * radius_m)
    if error > RING_TOLERANCE:
        raise RuntimeError(f"ring loop is {ring.length_m:.2f} m, {error:.2%} off 2 pi R")
    return ring


def _netconvert_ring(
    net_file: Path,
    radius_m: float,
    lanes: int,
    speed_limit_mps: float,
    lane_width_m: float,
    arc_points: int,
    edges: int = 2,
) -> None:
    out = net_file.parent
    ids = edge_ids(edges)
    nodes_ids = ("bottom", "top") if edges == 2 else tuple(f"n{i}" for i in range(edges))
    angle = [-math.pi / 2 + 2 * math.pi * i / edges for i in range(edges + 1)]
    nodes = (
        "<nodes>\n"
        + "".join(
            f'  <node id="{nid}" x="{_xy(radius_m, a)[0]}" y="{_xy(radius_m, a)[1]}" '
            'type="priority"/>\n'
            for nid, a in zip(nodes_ids, angle, strict=False)
        )
        + "</nodes>\n"
    )
    common = (
        f'numLanes="{lanes}" speed="{speed_limit_mps}" width="{lane_width_m}" '
        'spreadType="center" priority="1"'
    )
    edges_xml = (
        "<edges>\n"
        + "".join(
            f'  <edge id="{ids[i]}" from="{nodes_ids[i]}" to="{nodes_ids[(i + 1) % edges]}" '
            f'{common} shape="{_arc(radius_m, angle[i], angle[i + 1], arc_points)}"/>\n'
            for i in range(edges)
        )
        + "</edges>\n"
    )
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        nod, edg = Path(tmp) / "ring.nod.xml", Path(tmp) / "ring.edg.xml"
        nod.write_text(nodes, encoding="utf-8")
        edg.write_text(edges_xml, encoding="utf-8")
        cmd = [
            sumolib.checkBinary("netconvert"),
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
            "--no-warnings",
            "true",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"netconvert failed: {proc.stderr.strip().splitlines()[-1:]}")


def read_ring(net_file: str | Path, radius_m: float, edges: int = 2) -> RingNetwork:
    """Read a ring net file: loop length and ring offsets of every road along lane 0."""
    net = sumolib.net.readNet(str(net_file), withInternal=True)
    ids = edge_ids(edges)
    offsets: dict[str, float] = {}
    lengths: dict[str, float] = {}
    shape_s: list[float] = []
    shape_xy: list[tuple[float, float]] = []
    s = 0.0
    lane = net.getEdge(ids[0]).getLane(0)
    lanes = net.getEdge(ids[0]).getLaneNumber()
    while True:
        offsets[lane.getEdge().getID()] = s
        lengths[lane.getEdge().getID()] = lane.getLength()
        pts = lane.getShape()
        seg = [math.dist(a, b) for a, b in itertools.pairwise(pts)]
        scale = lane.getLength() / sum(seg) if sum(seg) > 0 else 0.0
        along = s
        for k, pt in enumerate(pts):
            if k:
                along += seg[k - 1] * scale
            if not shape_s or along > shape_s[-1] + 1e-9:
                shape_s.append(along)
                shape_xy.append((float(pt[0]), float(pt[1])))
        s += lane.getLength()
        conns = [c for c in lane.getOutgoing() if c.getToLane().getIndex() == 0]
        if not conns:
            raise RuntimeError(f"{net_file}: the ring is not closed at {lane.getID()}")
        via = conns[0].getViaLaneID()
        lane = net.getLane(via) if via else conns[0].getToLane()
        if lane.getEdge().getID() in offsets:
            break
        if len(offsets) > 4 * edges + 100:
            raise RuntimeError(f"{net_file}: the ring does not close")
    shape_s.append(s)  # closed: the loop's end is its start
    shape_xy.append(shape_xy[0])
    return RingNetwork(
        Path(net_file),
        radius_m,
        lanes,
        s,
        offsets,
        ids,
        tuple(lengths[e] for e in ids),
        tuple(shape_s),
        tuple(shape_xy),
    )
