"""Equipped cars keep the rules SUMO's own drivers keep on a user's network (red and yellow
lights, right of way, stop signs, speed limits), and the red-light passes, emergency
brakings and junction collisions of plain and equipped cars are counted alike."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import sumolib
from hsc_cosim.analysis.rules import excess_p, rules_section

from hsc_cosim import api
from hsc_cosim.models.traffic_rules import (
    approach_speed_mps,
    brake_gap_m,
    foe_blocks,
    link_table,
    signal_passes,
    stop_decel_mps2,
    stop_line_ahead,
    time_to_cover_s,
)

# ---------------------------------------------------------------- the rules, as numbers


def test_the_brake_gap_is_sumos_euler_brake_gap():
    # 10 m/s at 4.5 m/s2 in 0.1 s steps: 22 steps of 0.45 m/s less, then less than one
    v, b, dt = 10.0, 4.5, 0.1
    speeds, x = v, 0.0
    while speeds - b * dt >= 0:
        speeds -= b * dt
        x += speeds * dt
    assert brake_gap_m(v, b, dt) == pytest.approx(x)
    assert brake_gap_m(0.0, b, dt) == 0.0
    assert brake_gap_m(v, b, 1e-6) == pytest.approx(v * v / (2 * b), rel=1e-3)  # continuous


def test_yellow_stops_a_car_only_when_it_can_still_stop_and_red_always():
    stop = stop_decel_mps2(4.5, 9.0)
    assert stop == 4.5 and stop_decel_mps2(2.0, 9.0) == 3.0 and stop_decel_mps2(1.0, 2.5) == 2.5
    far, near = 40.0, 5.0  # 12 m/s: brake gap about 15 m
    assert stop_line_ahead("y", True, False, far, 12.0, 4.5, stop, 0.1)
    assert not stop_line_ahead("y", True, False, near, 12.0, 4.5, stop, 0.1)
    assert stop_line_ahead("r", False, False, near, 12.0, 4.5, stop, 0.1)
    assert stop_line_ahead("u", False, False, far, 0.0, 4.5, stop, 0.1)  # red-yellow: not yet
    assert not stop_line_ahead("G", True, False, near, 12.0, 4.5, stop, 0.1)


def test_a_stop_sign_holds_until_sumo_opens_it_and_a_foe_while_the_car_can_stop():
    assert stop_line_ahead("s", False, False, 200.0, 10.0, 4.5, 4.5, 0.1)
    assert not stop_line_ahead("s", True, False, 2.0, 0.0, 4.5, 4.5, 0.1)  # waited: open
    assert stop_line_ahead("s", True, True, 2.0, 0.0, 4.5, 4.5, 0.1)  # waited, a foe comes
    assert stop_line_ahead("m", True, True, 60.0, 10.0, 4.5, 4.5, 0.1)
    assert not stop_line_ahead("m", True, True, 5.0, 10.0, 4.5, 4.5, 0.1)  # gone: too near
    assert not stop_line_ahead("m", False, False, 10.0, 10.0, 4.5, 4.5, 0.1)


def test_a_foe_blocks_when_its_time_in_the_conflict_area_overlaps_the_cars():
    ego = (time_to_cover_s(20.0, 10.0, 2.0, 10.0), time_to_cover_s(30.0, 10.0, 2.0, 10.0))
    assert ego == (2.0, 3.0)
    assert time_to_cover_s(9.0, 0.0, 2.0, 10.0) == pytest.approx(3.0)  # 9 m from standstill
    assert time_to_cover_s(50.0, 0.0, 2.0, 10.0) == pytest.approx(5.0 + 25.0 / 10.0)
    assert foe_blocks(ego, (35.0, 45.0), 10.0)  # 3.5-4.5 s: within the 1 s gap
    assert not foe_blocks(ego, (45.0, 55.0), 10.0)  # 4.5 s: clear
    assert not foe_blocks(ego, (2.0, 8.0), 10.0)  # 0.2-0.8 s: gone before the car comes
    assert foe_blocks(ego, (2.0, 25.0), 10.0)  # 0.2-2.5 s: still there when it comes
    assert foe_blocks(ego, (-1.0, 3.0), 10.0)  # in the area now
    assert not foe_blocks(ego, (-9.0, -1.0), 10.0) and not foe_blocks(ego, (5.0, 9.0), 0.0)


def test_a_lower_limit_ahead_caps_the_speed_so_that_braking_reaches_it():
    v = approach_speed_mps(6.0, 20.0, 2.0)
    assert v == pytest.approx(math.sqrt(36.0 + 80.0))
    assert approach_speed_mps(6.0, 0.0, 2.0) == 6.0 and approach_speed_mps(6.0, -1.0, 2.0) == 6.0


def test_red_light_passes_are_the_crossings_on_red_timed_as_the_rows():
    links = {"J": [[("a_0", "b_0", ":J_0_0")], [("c_0", "d_0", ":J_1_0")]]}
    table = link_table(links)
    assert table[("a_0", ":J_0_0")] == ("J", 0) and table[("a_0", "b_0")] == ("J", 0)
    states = {"J": [(0.0, "Gr"), (10.0, "yr"), (13.0, "rG")]}
    crossings = [
        ("a_0", ":J_0_0", 9.9, False),  # green
        ("a_0", ":J_0_0", 12.0, True),  # yellow
        ("a_0", "b_0", 13.0, True),  # the step that saw red (no internal lane)
        ("c_0", ":J_1_0", 13.0, False),  # green for the other approach
        ("c_0", ":J_1_0", 5.0, False),  # red
        ("a_0", "a_1", 20.0, False),
    ]  # a lane change: no link
    assert signal_passes(crossings, table, states) == {
        "signal_passes": 3,
        "red_light_passes": 1,
        "equipped_signal_passes": 2,
        "equipped_red_light_passes": 1,
    }
    assert signal_passes(crossings, table, states, after_s=10.0)["red_light_passes"] == 0


def test_the_excess_test_of_equipped_counts_against_plain_ones():
    assert excess_p(0, 0, 1.0, 4.0) == 1.0
    assert excess_p(3, 0, 1.0, 4.0) == pytest.approx(0.2**3)  # all three in a fifth
    assert excess_p(1, 4, 1.0, 4.0) > 0.5  # the same rate
    assert excess_p(5, 5, 1.0, 9.0) < 0.01


# ---------------------------------------------------------------- the networks, on SUMO


def _net(folder: Path, name: str, junction: str, speed_n: float = 13.89) -> Path:
    """A four-arm junction of type ``junction``: W-E the major road, S-N the minor."""
    (folder / f"{name}.nod.xml").write_text(
        f'<nodes><node id="W" x="-300" y="0"/><node id="C" x="0" y="0" type="{junction}"/>'
        '<node id="E" x="300" y="0"/><node id="S" x="0" y="-300"/>'
        '<node id="N" x="0" y="300"/></nodes>\n'
    )
    edge = '<edge id="{}" from="{}" to="{}" numLanes="1" speed="{}" priority="{}"/>'
    (folder / f"{name}.edg.xml").write_text(
        "<edges>"
        + "".join(
            edge.format(e, a, b, speed_n, p)
            for e, a, b, p in (
                ("WC", "W", "C", 2),
                ("CE", "C", "E", 2),
                ("SC", "S", "C", 1),
                ("CN", "C", "N", 1),
            )
        )
        + "</edges>\n"
    )
    net = folder / f"{name}.net.xml"
    subprocess.run(
        [
            sumolib.checkBinary("netconvert"),
            "-n",
            str(folder / f"{name}.nod.xml"),
            "-e",
            str(folder / f"{name}.edg.xml"),
            "-o",
            str(net),
            "--no-turnarounds",
            "true",
        ],
        check=True,
        capture_output=True,
    )
    return net


def _cfg(
    folder: Path, name: str, net: Path, routes: str, end_s: float, additional: str = ""
) -> Path:
    (folder / f"{name}.rou.xml").write_text(f"<routes>{routes}</routes>\n")
    extra = ""
    if additional:
        (folder / f"{name}.add.xml").write_text(f"<additional>{additional}</additional>\n")
        extra = f'<additional-files value="{name}.add.xml"/>'
    cfg = folder / f"{name}.sumocfg"
    cfg.write_text(f"""<configuration><input><net-file value="{net.name}"/>
<route-files value="{name}.rou.xml"/>{extra}</input>
<time><begin value="0"/><end value="{end_s}"/><step-length value="0.1"/></time></configuration>
""")
    return cfg


@pytest.fixture(scope="module")
def red_junction(tmp_path_factory) -> Path:
    """One signalised junction whose western approach is red for the whole run; 20 cars
    drive at it."""
    folder = tmp_path_factory.mktemp("red")
    net = _net(folder, "red", "traffic_light")
    return _cfg(
        folder,
        "red",
        net,
        '<flow id="f" begin="0" end="40" number="20" from="WC" to="CE" departSpeed="max"/>',
        120,
        '<tlLogic id="C" type="static" programID="red" offset="0">'
        '<phase duration="1000" state="GGrr"/></tlLogic>',
    )


def _last_lanes(run_dir: Path) -> dict[str, str]:
    t = pq.read_table(run_dir / "trajectories.parquet", columns=["t_s", "veh_id", "lane"])
    last: dict[str, str] = {}
    for vid, lane in zip(t["veh_id"].to_pylist(), t["lane"].to_pylist(), strict=True):
        if lane is not None:
            last[vid] = lane
    return last


RED_CASES = [
    ("idm", 1.0, "pi_saturation"),
    *[
        (c, p, k)
        for c in ("automated", "haptic", "manual")
        for p in (0.5, 1.0)
        for k in ("follower_stopper", "pi_saturation")
    ],
]


@pytest.mark.sumo
@pytest.mark.parametrize("condition, share, law", [("automated", 0.0, "pi_saturation"), *RED_CASES])
def test_no_car_drives_through_a_red_light_at_any_share_or_condition(
    red_junction, tmp_path, condition, share, law
):
    settings = {"penetration": share, "controller.kind": law, "metrics.warmup_s": 0.0}
    res = api.run(red_junction, condition, tmp_path / "run", settings)
    last = _last_lanes(res.out_dir)
    assert len(last) == 20
    assert set(last.values()) == {"WC_0"}  # every car still waits at the light
    m = res.metrics
    assert m["signal_passes"] == m["equipped_signal_passes"] == 0
    assert m["red_light_passes"] == m["equipped_red_light_passes"] == 0
    assert m["collisions"] == 0 and m["junction_collisions"] == 0
    signals = json.loads((res.out_dir / "signals.json").read_text())
    assert signals["states"]["C"][0][1] == "GGrr" and len(signals["states"]["C"]) == 1


@pytest.mark.sumo
def test_the_red_light_count_sees_cars_a_script_drives_through_red(red_junction, tmp_path):
    """The count can fail: a researcher's own script switches SUMO's red-light check off
    for its cars (speed mode 0) and drives them through; the listener records them."""
    import libsumo

    from hsc_cosim.session.listener import EquippedCars

    libsumo.start(
        ["sumo", "-c", str(red_junction), "--no-step-log", "true", "--no-warnings", "true"]
    )
    try:
        cars = EquippedCars(
            red_junction, tmp_path / "run", {"penetration": 0.0, "metrics.warmup_s": 0.0}
        )
        listener = libsumo.addStepListener(cars)
        for _ in range(1200):
            for vid in libsumo.simulation.getDepartedIDList():
                libsumo.vehicle.setSpeedMode(vid, 0)
                libsumo.vehicle.setSpeed(vid, 12.0)
            libsumo.simulationStep()
        metrics = cars.close()
        libsumo.removeStepListener(listener)  # libsumo keeps it for the next simulation
    finally:
        libsumo.close()
    assert metrics["signal_passes"] == 20 and metrics["red_light_passes"] == 20
    assert metrics["equipped_signal_passes"] == 0


@pytest.fixture(scope="module")
def signal_grid(tmp_path_factory) -> Path:
    """A 3 x 3 signalised grid (netgenerate's lights) with random trips."""
    folder = tmp_path_factory.mktemp("grid")
    net = folder / "grid.net.xml"
    subprocess.run(
        [
            sumolib.checkBinary("netgenerate"),
            "--grid",
            "--grid.number",
            "3",
            "--grid.length",
            "150",
            "--default-junction-type",
            "traffic_light",
            "--seed",
            "5",
            "-o",
            str(net),
        ],
        check=True,
        capture_output=True,
    )
    rng = np.random.default_rng(5)
    fringe = ["A0A1", "A2A1", "C0C1", "C2C1", "A0B0", "C0B0", "A2B2", "C2B2"]
    ends = {
        "A0A1": "A1A2",
        "A2A1": "A1A0",
        "C0C1": "C1C2",
        "C2C1": "C1C0",
        "A0B0": "B0C0",
        "C0B0": "B0A0",
        "A2B2": "B2C2",
        "C2B2": "B2A2",
    }
    trips = "".join(
        f'<trip id="t{i}" depart="{i * 1.0:.1f}" from="{f}" to="{ends[f]}" departSpeed="max"/>'
        for i, f in enumerate(rng.choice(fringe, 420))
    )
    return _cfg(folder, "grid", net, trips, 430)


@pytest.mark.sumo
@pytest.mark.parametrize("law", ["follower_stopper", "pi_saturation"])
def test_on_a_signalised_grid_equipped_and_plain_cars_pass_on_red_equally_rarely(
    signal_grid, tmp_path, law
):
    settings = {"penetration": 0.3, "controller.kind": law, "metrics.warmup_s": 60.0}
    res = api.run(signal_grid, "automated", tmp_path / "run", settings)
    m = res.metrics
    assert m["signal_passes"] > 200 and m["equipped_signal_passes"] > 60
    assert m["red_light_passes"] == 0 and m["equipped_red_light_passes"] == 0
    assert m["junction_collisions"] == m["equipped_junction_collisions"] == m["collisions"] == 0


@pytest.mark.sumo
def test_the_moves_seen_each_step_are_the_every_step_trajectories_whatever_is_recorded(
    signal_grid, tmp_path
):
    """The session watches the stop lines at every step (``signals.json`` ``crossings``):
    exactly the moves an every-step FCD shows, so a run recorded every second counts the
    same red-light passes as its full recording."""
    from hsc_cosim.metrics.lights import Moves
    from hsc_cosim.storage.atomic import table_batches

    settings = {"penetration": 0.3, "metrics.warmup_s": 60.0}
    runs = {
        r: api.run(signal_grid, "automated", tmp_path / r, settings | {"output.recording": r})
        for r in ("all", "default")
    }
    signals = json.loads((tmp_path / "all" / "signals.json").read_text())
    moves = Moves({c[0] for per in signals["links"].values() for k in per for c in k})
    columns = ["t_s", "veh_id", "is_ego", "speed_mps", "lane"]
    for batch in table_batches(tmp_path / "all" / "trajectories.parquet", columns, 50_000):
        moves.add(batch)
    key = lambda m: (round(m[2], 6), m[0], m[1], bool(m[3]))  # noqa: E731
    assert len(moves.moves) > 300
    assert sorted(map(key, signals["crossings"])) == sorted(map(key, moves.moves))
    passes = [k for k in runs["all"].metrics if k.endswith("signal_passes")]
    assert runs["all"].metrics["signal_passes"] > 200
    assert {k: runs["default"].metrics[k] for k in passes} == {
        k: runs["all"].metrics[k] for k in passes
    }
    info = json.loads((tmp_path / "default" / "run.json").read_text())
    assert info["recording"]["period_s"] == 1.0


@pytest.fixture(scope="module")
def minor_road(tmp_path_factory) -> dict[str, Path]:
    """A priority junction and a stop sign: the major road W-E, the minor S-N; only the
    minor road's cars (vType ``minor``) may be equipped."""
    folder = tmp_path_factory.mktemp("minor")
    routes = (
        '<vType id="major"/><vType id="minor"/>'
        '<flow id="major" type="major" begin="0" end="300" vehsPerHour="700" from="WC" '
        'to="CE" departSpeed="max"/>'
        '<flow id="minor" type="minor" begin="0" end="300" vehsPerHour="400" from="SC" '
        'to="CN" departSpeed="max"/>'
    )
    return {
        kind: _cfg(folder, kind, _net(folder, kind, kind), routes, 320)
        for kind in ("priority", "priority_stop")
    }


def _minor_runs(cfg: Path, out: Path, share: float) -> tuple[dict, dict]:
    res = api.run(
        cfg,
        "automated",
        out,
        {
            "penetration": share,
            "equipped.types": ["minor"],
            "controller.kind": "pi_saturation",
            "metrics.warmup_s": 0.0,
        },
    )
    return res.metrics, res.run_info


def _crossed(run_dir: Path, prefix: str = "minor.") -> set[str]:
    """The cars of ``prefix`` that drove onto the junction."""
    t = pq.read_table(run_dir / "trajectories.parquet", columns=["veh_id", "lane"])
    return {
        v
        for v, lane in zip(t["veh_id"].to_pylist(), t["lane"].to_pylist(), strict=True)
        if v.startswith(prefix) and lane and lane.startswith(":C")
    }


@pytest.mark.sumo
def test_at_a_priority_junction_equipped_cars_yield_as_sumos_drivers_do(minor_road, tmp_path):
    plain, _ = _minor_runs(minor_road["priority"], tmp_path / "p0", 0.0)
    m, info = _minor_runs(minor_road["priority"], tmp_path / "p1", 1.0)
    assert info["equipped_seated"] >= 30  # every minor-road car
    assert m["collisions"] == m["junction_collisions"] == m["equipped_junction_collisions"] == 0
    assert m["emergency_brakings"] == plain["emergency_brakings"] == 0  # no major car cut off
    assert m["equipped_emergency_brakings"] == 0  # it slows for its foes, not clamped
    # as many got across as SUMO's own drivers did: yielding, not stuck
    assert len(_crossed(tmp_path / "p1")) >= len(_crossed(tmp_path / "p0")) - 1


@pytest.mark.sumo
def test_at_a_stop_sign_every_equipped_car_stops_before_it_goes(minor_road, tmp_path):
    _minor_runs(minor_road["priority_stop"], tmp_path / "p0", 0.0)
    m, info = _minor_runs(minor_road["priority_stop"], tmp_path / "p1", 1.0)
    assert m["collisions"] == m["junction_collisions"] == m["equipped_junction_collisions"] == 0
    assert m["emergency_brakings"] == 0  # no major car cut off
    t = pq.read_table(tmp_path / "p1" / "trajectories.parquet").to_pandas()
    minor = t[t["veh_id"].str.startswith("minor.")]
    length = minor.loc[minor["lane"] == "SC_0", "pos_m"].max()  # about the stop line
    crossed = _crossed(tmp_path / "p1")
    approach = minor[(minor["lane"] == "SC_0") & (minor["pos_m"] > length - 30.0)]
    slowest = approach.groupby("veh_id")["speed_mps"].min()
    assert info["equipped_seated"] >= 30 and len(crossed) >= 10
    assert (slowest.reindex(sorted(crossed)) < 0.1).all()  # a halt before every crossing
    # and they get across about as SUMO's own drivers do (a halt remembered, as SUMO does)
    assert len(crossed) >= 0.75 * len(_crossed(tmp_path / "p0"))


@pytest.mark.sumo
def test_equipped_cars_slow_for_a_junctions_turning_speed_before_they_reach_it(tmp_path):
    """A right turn (netconvert's turning speed, well below the road's) taken by equipped
    cars alone: they slow down for it on the approach, as SUMO's drivers do, and SUMO
    never has to clamp them (no emergency braking)."""
    net = _net(tmp_path, "turn", "priority")
    cfg = _cfg(
        tmp_path,
        "turn",
        net,
        '<vType id="t" speedDev="0"/><flow id="f" type="t" '
        'begin="0" end="200" vehsPerHour="300" from="SC" to="CE" departSpeed="max"/>',
        210,
    )
    turn = next(
        lane.getSpeed()
        for e in sumolib.net.readNet(str(net), withInternal=True).getEdges()
        if e.getID().startswith(":C")
        for lane in e.getLanes()
    )
    assert turn < 9.0
    res = api.run(
        cfg,
        "automated",
        tmp_path / "run",
        {"penetration": 1.0, "controller.kind": "follower_stopper", "metrics.warmup_s": 0.0},
    )
    assert res.metrics["equipped_emergency_brakings"] == 0
    t = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pandas()
    on_turn = t[t["lane"].str.startswith(":C")]
    assert len(on_turn) and on_turn["speed_mps"].max() <= turn + 0.01


def test_a_study_report_warns_when_equipped_cars_break_a_rule_plain_cars_keep():
    import pandas as pd

    rows = []
    for seed in (1, 2):
        base = {
            "controller": "follower_stopper",
            "condition": "automated",
            "seed": seed,
            "signal_passes": 500,
            "equipped_signal_passes": 0,
            "red_light_passes": 0,
            "equipped_red_light_passes": 0,
            "emergency_brakings": 0,
            "equipped_emergency_brakings": 0,
            "junction_collisions": 0,
            "equipped_junction_collisions": 0,
            "teleports": 0,
            "equipped_teleports": 0,
            "plain_vehicle_h": 20.0,
            "equipped_vehicle_h": 0.0,
        }
        rows.append({**base, "penetration": 0.0})
        rows.append(
            {
                **base,
                "penetration": 0.2,
                "signal_passes": 400,
                "equipped_signal_passes": 100,
                "equipped_red_light_passes": 4,
                "red_light_passes": 1,
                "plain_vehicle_h": 16.0,
                "equipped_vehicle_h": 4.0,
                "equipped_emergency_brakings": seed - 1,
            }
        )  # one: by chance
    table, warnings = rules_section(pd.DataFrame(rows))
    assert any("red-light passes" in line and "8 (40 per 1000" in line for line in table)
    assert len([w for w in warnings if w]) == 1 and "red-light passes" in warnings[0]
    rows[3]["equipped_red_light_passes"] = 0
    rows[1]["equipped_red_light_passes"] = 0
    assert not [w for w in rules_section(pd.DataFrame(rows))[1] if w]


@pytest.mark.sumo
def test_fuel_per_km_is_undefined_when_the_cars_stand(red_junction, tmp_path):
    """Every car waits at the red light from the warm-up on: next to no distance is
    driven, and fuel per km (idling fuel over it) is undefined, not astronomical."""
    res = api.run(
        red_junction, "automated", tmp_path / "run", {"penetration": 0.0, "metrics.warmup_s": 100.0}
    )
    m = res.metrics
    assert m["fuel_ml_per_km"] is None and m["co2_g_per_km"] is None
    assert any("fuel and CO2 per km are undefined" in w for w in m["warnings"])
