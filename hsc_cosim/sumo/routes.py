"""The routes SUMO is given: the ring's cars (placed behind the ego) and an open
road's plain and equipped vTypes, flows and placed cars, and the edge outputs a
session asks for."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hsc_cosim.scenario.open_road import HighwayScenario, OpenRoadScenario
from hsc_cosim.scenario.schema import RingScenario
from hsc_cosim.sumo_net.highway import HighwayNetwork, build_highway
from hsc_cosim.sumo_net.ring import RingNetwork, build_ring

EQUIPPED, PLAIN = "equipped", "plain"


RING_EDGE_M = 1500.0  # a long ring is cut into edges of at most this (see sumo_net.ring)


def _vtypes(scn: HighwayScenario) -> list[str]:
    """The plain and equipped vTypes (IDM, LC2013), in a ``mix`` distribution by
    ``penetration`` (the on-ramp's flows draw from it)."""
    t, p = scn.traffic, scn.penetration
    common = (
        f'length="{t.length_m}" minGap="{t.min_gap_m}" accel="{t.accel_mps2}" '
        f'decel="{t.decel_mps2}" tau="{t.tau_s}" carFollowModel="IDM" laneChangeModel="LC2013"'
    )
    return [
        '  <vTypeDistribution id="mix">\n',
        f'    <vType id="{PLAIN}" {common} sigma="0" speedDev="{t.speed_factor_dev}" '
        f'probability="{1.0 - p}"/>\n',
        f'    <vType id="{EQUIPPED}" {common} sigma="0" speedDev="0" '
        f'maxSpeed="{scn.vehicle.max_speed_mps}" color="0,0,1" probability="{p}"/>\n',
        "  </vTypeDistribution>\n",
    ]


def write_highway_routes(scn: HighwayScenario, hw: HighwayNetwork, path: Path) -> None:
    """Route file of the on-ramp road: plain and equipped cars by ``penetration``, two
    flows."""
    t = scn.traffic
    lines = [
        "<routes>\n",
        *_vtypes(scn),
        f'  <route id="main" edges="{" ".join(hw.main_route)}"/>\n',
        f'  <route id="ramp" edges="{" ".join(hw.ramp_route)}"/>\n',
    ]
    for name, flow in (("main", t.main_veh_per_hour), ("ramp", t.ramp_veh_per_hour)):
        if flow > 0:
            lane = "best" if name == "main" else "0"
            lines.append(
                f'  <flow id="{name}" type="mix" route="{name}" begin="0" end="{scn.duration_s}" '
                f'vehsPerHour="{flow}" departLane="{lane}" departSpeed="max"/>\n'
            )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")


def idm_equilibrium_speed_mps(
    gap_m: float, v0_mps: float, tau_s: float, min_gap_m: float, delta: float = 4.0
) -> float:
    """The IDM's steady speed at bumper-to-bumper ``gap_m`` (Treiber et al. 2000).

    In equilibrium the leader's speed equals the follower's, so the desired gap is
    ``s* = s0 + v T`` and the IDM's acceleration vanishes where
    ``gap = s* / sqrt(1 - (v / v0)^delta)``; solved for ``v`` by bisection.
    """
    if gap_m <= min_gap_m:
        return 0.0
    lo, hi = 0.0, v0_mps
    for _ in range(60):
        v = 0.5 * (lo + hi)
        if (min_gap_m + v * tau_s) / math.sqrt(1.0 - (v / v0_mps) ** delta) < gap_m:
            lo = v
        else:
            hi = v
    return lo


def write_ring_routes(
    scn: HighwayScenario, ring: RingNetwork, path: Path, rng: np.random.Generator
) -> int:
    """Routes of the closed ring: every lane filled at the start; return the car count.

    ``density_veh_per_km_lane`` cars per lane, evenly spaced (lanes staggered by a
    fraction of the spacing) with a uniform +-``placement_jitter_m`` jitter, all at the
    IDM's equilibrium speed of that spacing, each equipped with probability
    ``penetration`` (drawn from ``rng``). Every car's route goes round the ring for
    longer than the session.
    """
    t, n = scn.traffic, scn.network
    per_lane = max(1, round(t.density_veh_per_km_lane * ring.length_m / 1000.0))
    spacing = ring.length_m / per_lane
    jitter = min(t.placement_jitter_m, 0.5 * (spacing - t.length_m - t.min_gap_m))
    v_eq = idm_equilibrium_speed_mps(spacing - t.length_m, n.speed_limit_mps, t.tau_s, t.min_gap_m)
    fastest = max(scn.vehicle.max_speed_mps, 2.0 * n.speed_limit_mps)
    laps = math.ceil(scn.duration_s * fastest / ring.length_m) + 2
    lines = ["<routes>\n", *_vtypes(scn)]
    lines += ring.route_lines(laps)
    equipped = rng.random((n.lanes, per_lane)) < scn.penetration
    offsets = rng.uniform(-1.0, 1.0, (n.lanes, per_lane)) * max(jitter, 0.0)
    for lane in range(n.lanes):
        for i in range(per_lane):
            ring_m = (i + lane / n.lanes) * spacing + offsets[lane, i]
            edge, pos = ring.road_position(ring_m)
            vtype = EQUIPPED if equipped[lane, i] else PLAIN
            lines.append(
                f'  <vehicle id="l{lane}.{i}" type="{vtype}" route="from_{edge}" depart="0" '
                f'departPos="{pos:.3f}" departLane="{lane}" departSpeed="{v_eq:.3f}" '
                'insertionChecks="none"/>\n'  # IDM's own steady state: safe as placed
            )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")
    return per_lane * n.lanes


def edge_output_begin_s(scn: OpenRoadScenario) -> float:
    """SUMO's time at which the edge outputs start: the first step at or after the metrics'
    warm-up (SUMO's edge data begins on a step: at a time between two steps it wrote
    nothing, so flow and fuel were empty)."""
    steps = math.ceil(scn.metrics.warmup_s / scn.step_length_s - 1e-9)
    return round(scn.start_s + steps * scn.step_length_s, 6)


def write_edge_output(path: Path, begin_s: float, traffic: bool, emissions: bool) -> Path | None:
    """A SUMO additional file of edge-based outputs from ``begin_s`` to the end, beside it:
    ``edges.xml`` (each edge's sampled seconds, mean speed, entered and left: ``traffic``)
    and ``emissions.xml`` (HBEFA: ``emissions``); None when neither is asked for (see
    :func:`convert_edge_output`)."""
    lines = []
    if traffic:
        lines.append(
            f'    <edgeData id="traffic" file="edges.xml" begin="{begin_s!r}" '
            'excludeEmpty="true"/>\n'
        )
    if emissions:
        lines.append(
            f'    <edgeData id="emissions" type="emissions" file="emissions.xml" '
            f'begin="{begin_s!r}" excludeEmpty="true"/>\n'
        )
    if not lines:
        return None
    path.write_text("<additional>\n" + "".join(lines) + "</additional>\n", encoding="utf-8")
    return path


def build_road(scn: HighwayScenario, sumo_dir: Path, routes: Path, info: dict) -> HighwayNetwork:
    """The network and routes of ``scn``'s layout (``info`` gets the road's length)."""
    n = scn.network
    info["layout"] = n.layout
    if n.layout == "ring":
        edges = max(2, math.ceil(n.length_m / RING_EDGE_M))
        points = math.ceil(2.0 * math.pi / edges / 0.05)  # chords of 0.05 rad: 1e-4 short
        ring = build_ring(
            sumo_dir,
            n.length_m / (2.0 * math.pi),
            n.lanes,
            n.speed_limit_mps,
            n.lane_width_m,
            arc_points=points,
            edges=edges,
        )
        info["vehicles_placed"] = write_ring_routes(
            scn, ring, routes, np.random.default_rng(scn.seed)
        )
        hw = HighwayNetwork(ring.net_file, ring.length_m, n.lanes, math.nan, ring.edge_ids, ())
    else:
        hw = build_highway(
            sumo_dir,
            n.length_m,
            n.lanes,
            n.speed_limit_mps,
            n.ramp_at_m,
            accel_lane_m=n.accel_lane_m,
        )
        write_highway_routes(scn, hw, routes)
    info["road_length_m"] = hw.length_m
    return hw


EGO_ID = "ego"


@dataclass(frozen=True)
class Placement:
    """Vehicle ids ahead-to-behind with their initial ring coordinate (front bumper)."""

    veh_ids: tuple[str, ...]
    ring_m: tuple[float, ...]


def traffic_ids(n: int) -> tuple[str, ...]:
    return tuple(f"car{i:02d}" for i in range(1, n + 1))


def initial_placement(
    scn: RingScenario, ring_length_m: float, rng: np.random.Generator
) -> Placement:
    """Ego first, then the traffic cars behind it (paper: bunched behind the ego).

    ``bunched``: the traffic cars stand at ``bunched_spacing_m`` front-to-front behind
    the ego, leaving the rest of the ring free ahead of it, so the ego drives into the
    jam. ``uniform``: all cars equally spaced, each position jittered by
    N(0, uniform_perturbation_m) while keeping at least ``min_gap_m`` between cars.
    """
    t = scn.traffic
    n = t.n_vehicles + 1
    ego_ring_m = 0.75 * ring_length_m
    if t.placement == "bunched":
        back = np.arange(n) * t.bunched_spacing_m
        back[1:] += scn.vehicle.length_m - t.length_m
    else:
        spacing = ring_length_m / n
        jitter = rng.normal(0.0, t.uniform_perturbation_m, n)
        jitter[0] = 0.0
        limit = 0.5 * (spacing - t.length_m - t.min_gap_m)
        back = np.arange(n) * spacing + np.clip(jitter, -limit, limit)
    ring = (ego_ring_m - back) % ring_length_m
    return Placement((EGO_ID, *traffic_ids(t.n_vehicles)), tuple(float(s) for s in ring))


def _truncated_normal(rng: np.random.Generator, mean: float, std: float, n: int) -> np.ndarray:
    return mean + std * np.clip(rng.standard_normal(n), -3.0, 3.0)


def write_routes(
    scn: RingScenario, ring: RingNetwork, path: Path, rng: np.random.Generator, ego_is_sumo: bool
) -> Placement:
    """Write the route file and return the placement it encodes.

    The ego's vType is a plain IDM car like the traffic when ``ego_is_sumo`` (the
    ``idm`` baseline), otherwise a car whose speed the co-simulation sets each step.
    """
    t, veh = scn.traffic, scn.vehicle
    placement = initial_placement(scn, ring.length_m, rng)
    accel = np.maximum(_truncated_normal(rng, t.accel_mps2, t.accel_dev_mps2, t.n_vehicles), 0.05)
    speed_factor = _truncated_normal(rng, 1.0, t.speed_factor_dev, t.n_vehicles)
    fastest_mps = max(veh.max_speed_mps, scn.network.speed_limit_mps * 2.0)
    laps = math.ceil(scn.duration_s * fastest_mps / ring.length_m) + 2
    extra = "".join(f' {k}="{v}"' for k, v in sorted(t.eidm_params.items()))
    # SUMO's driverstate device (perception errors of any car-following model, at a fixed
    # awareness: nothing in the session changes it)
    device = (
        "/>\n"
        if t.awareness == 1.0
        else (
            '>\n    <param key="has.driverstate.device" value="true"/>\n'
            f'    <param key="device.driverstate.initialAwareness" value="{t.awareness}"/>\n'
            "  </vType>\n"
        )
    )

    def idm_type(vid: str, a: float, sf: float, length: float, min_gap: float) -> str:
        return (
            f'  <vType id="{vid}" carFollowModel="{t.car_follow_model}" accel="{a:.6f}" '
            f'decel="{t.decel_mps2}" emergencyDecel="{t.emergency_decel_mps2}" '
            f'tau="{t.tau_s}" minGap="{min_gap}" length="{length}" delta="{t.delta}" '
            f'sigma="0" speedFactor="{sf:.6f}" speedDev="0" '
            f'maxSpeed="{fastest_mps}"{extra}{device}'
        )

    lines = ["<routes>\n"]
    if ego_is_sumo:
        lines.append(idm_type("t_ego", t.accel_mps2, 1.0, veh.length_m, veh.min_gap_m))
    else:
        lines.append(
            f'  <vType id="t_ego" length="{veh.length_m}" minGap="{veh.min_gap_m}" '
            f'maxSpeed="{veh.max_speed_mps}" accel="10" decel="10" emergencyDecel="10" '
            'speedFactor="1" speedDev="0" sigma="0" color="0,0,1"/>\n'
        )
    for i, vid in enumerate(placement.veh_ids[1:]):
        lines.append(idm_type(f"t_{vid}", accel[i], speed_factor[i], t.length_m, t.min_gap_m))
    lines += ring.route_lines(laps)
    for vid, ring_m in zip(placement.veh_ids, placement.ring_m, strict=True):
        edge, pos = ring.road_position(ring_m)
        lines.append(
            f'  <vehicle id="{vid}" type="t_{vid}" route="from_{edge}" depart="0" '
            f'departPos="{pos:.3f}" departSpeed="0" departLane="0"/>\n'
        )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")
    return placement
