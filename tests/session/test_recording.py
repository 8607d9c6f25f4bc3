"""What an open road records (``output.recording``), with real SUMO: the default's rows are
the full recording's every second, its metrics within the measured tolerance of the full
recording's, ``run.json`` says what was recorded, and the ring records as before."""

import json

import numpy as np
import pandas as pd
import pytest

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.session.open_road import run_open_road_session
from hsc_cosim.session.ring import run_session
from tests.conftest import RING_YAML

pytestmark = pytest.mark.sumo

TOLERANCE = {
    "speed_std_mps": 0.2841,
    "stop_and_go_share": 0.02149,
    "mean_speed_mps": 0.8725,
    "flow_veh_per_h": 110.7,
    "travel_time_s": 8.621,
    "fuel_ml_per_km": 1.814,
}
"""The half-widths of the 95 % intervals of scenarios/highway.yaml's metrics over its
calibration seeds 1-5 under the full recording (docs/highway.md, Recording;
``experiments/recording_rate.py``): the default may differ from the full recording by
at most these."""


def _highway(recording: str) -> HighwayScenario:
    return HighwayScenario(
        duration_s=240.0,
        penetration=0.2,
        network={"length_m": 2500.0, "ramp_at_m": 1000.0},
        jam_trigger={"time_s": 100.0, "position_m": 2000.0},
        output={"recording": recording},
    )


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recording")
    return {r: run_open_road_session(_highway(r), tmp / r) for r in ("default", "all")}


def test_run_json_says_what_was_recorded(both):
    for name, period_s in (("default", 1.0), ("all", 0.1)):
        info = json.loads((both[name].out_dir / "run.json").read_text())
        assert info["recording"] == {"setting": name, "period_s": period_s, "vehicles": "all"}
        traj = pd.read_parquet(both[name].out_dir / "trajectories.parquet", columns=["t_s"])
        steps = np.diff(np.unique(traj["t_s"].to_numpy()))
        assert np.allclose(steps, period_s), name  # every period, none missed
        assert len(traj) == info["trajectory_rows"]


def test_the_default_holds_the_full_recordings_rows_every_second(both):
    """SUMO's FCD device every second writes exactly the full recording's rows at whole
    seconds (FCD time): recording less changes neither the traffic nor a value."""
    full = pd.read_parquet(both["all"].out_dir / "trajectories.parquet")
    label = full["t_s"] - 0.1
    whole = full[np.isclose(label, np.round(label), atol=1e-6)].reset_index(drop=True)
    default = pd.read_parquet(both["default"].out_dir / "trajectories.parquet")
    pd.testing.assert_frame_equal(default, whole)
    assert (
        both["default"].run_info["vehicles_inserted"] == both["all"].run_info["vehicles_inserted"]
    )


def test_the_defaults_metrics_stay_within_the_measured_tolerance(both):
    """Fails if the default recording's metrics drift beyond the half-widths measured on
    the calibration seeds (the table in docs/highway.md)."""
    default, full = both["default"].metrics, both["all"].metrics
    for key, tolerance in TOLERANCE.items():
        assert (default[key] is None) == (full[key] is None), key
        if full[key] is not None:
            assert abs(default[key] - full[key]) <= tolerance, (key, default[key], full[key])
    for key in ("vehicles", "equipped_share", "travel_time_s", "collisions"):
        assert default[key] == full[key], key  # SUMO's counts and trips: the same


def test_ring_runs_record_as_before(tmp_path):
    """The ring has no recording key: every car every step, and no ``recording`` entry."""
    scn = load_scenario(RING_YAML, duration_s=20.0)
    r = run_session(scn, out_dir=tmp_path / "ring")
    info = json.loads((r.out_dir / "run.json").read_text())
    assert "recording" not in info
    traj = pd.read_parquet(r.out_dir / "trajectories.parquet", columns=["t_s", "veh_id"])
    assert len(traj) == 200 * traj["veh_id"].nunique()  # 20 s of 0.1 s steps, every car


def test_a_default_run_replays_at_its_period(both):
    """A replay plays the rows as recorded: one frame a second, every car where it was."""
    from hsc_cosim.sumo.replay import replay

    played = replay(both["default"].out_dir)
    assert played["steps"] == 240  # 0.1 s to 239.1 s, one frame a second
    assert played["max_position_error_m"] < 0.01
