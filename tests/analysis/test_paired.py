"""Expectations against a baseline of the study, checked on the pairs the study makes: an
open road by traffic seed within a line (a share against its 0 % session, a controller
against another), the ring by participant (idm's one session against each); the whole
95 % t interval must pass the bound; a failed session fails the line. Tables written by
hand, so every number is known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hsc_cosim.analysis.paired import check_change
from scipy import stats as sps

from hsc_cosim.studies.expect import check, group_key, parse_expect

OPEN_ROAD_GROUPS = {
    group_key("automated"): "condition",
    group_key("0"): "penetration",
    group_key("0.2"): "penetration",
    group_key("controller=follower_stopper"): "controller",
    group_key("controller=pi_saturation"): "controller",
}


def _open_road(status_pi_2: str = "ok") -> pd.DataFrame:
    """0 % once per seed (its controller column the scenario's), then two controllers at
    20 %; rows out of seed order, so a pairing by position would be wrong."""
    rows = [
        (0.0, "follower_stopper", 1, 10.0),
        (0.0, "follower_stopper", 2, 12.0),
        (0.0, "follower_stopper", 3, 11.0),
        (0.2, "follower_stopper", 3, 8.8),
        (0.2, "follower_stopper", 1, 8.0),
        (0.2, "follower_stopper", 2, 9.0),
        (0.2, "pi_saturation", 2, 12.0),
        (0.2, "pi_saturation", 1, 7.0),
        (0.2, "pi_saturation", 3, 9.9),
    ]
    t = pd.DataFrame(rows, columns=["penetration", "controller", "seed", "speed_std_mps"])
    t["condition"] = "automated"
    t["status"] = "ok"
    t.loc[(t["controller"] == "pi_saturation") & (t["seed"] == 2), "status"] = status_pi_2
    return t


def _t_interval(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    return sps.t.interval(0.95, x.size - 1, loc=x.mean(), scale=sps.sem(x))


def _check(text: str, table: pd.DataFrame, open_road: bool = True, groups=OPEN_ROAD_GROUPS):
    e = parse_expect(text, groups, ["speed_std_mps", "platoon_speed_std_mps"])
    return check_change(e, table, open_road, [])


def test_a_share_against_zero_is_paired_by_seed_per_line_and_needs_its_whole_interval():
    results = _check("0.2:speed_std_mps<=0:-10%", _open_road())
    by_line = {r.line: r for r in results}
    assert set(by_line) == {
        "condition=automated, controller=follower_stopper",
        "condition=automated, controller=pi_saturation",
    }
    fs = by_line["condition=automated, controller=follower_stopper"]
    rel = np.array([8.0 / 10 - 1, 9.0 / 12 - 1, 8.8 / 11 - 1])  # seed by seed
    assert fs.value == pytest.approx(rel.mean()) and fs.n == 3
    assert fs.ci == pytest.approx(_t_interval(rel))
    assert fs.ci[1] < -0.10 and fs.held
    pi = by_line["condition=automated, controller=pi_saturation"]
    rel = np.array([7.0 / 10 - 1, 12.0 / 12 - 1, 9.9 / 11 - 1])
    assert pi.value == pytest.approx(rel.mean()) and pi.value < -0.10  # the estimate passes
    assert pi.ci == pytest.approx(_t_interval(rel)) and pi.ci[1] > -0.10
    assert not pi.held  # ... its interval does not: conservative
    assert "over 3 pairs (by seed)" in pi.text and "[" in pi.text


def test_a_difference_against_zero_and_against_another_controller():
    (r,) = [
        r
        for r in _check("0.2:speed_std_mps<=share=0", _open_road())
        if r.line.endswith("follower_stopper")
    ]
    d = np.array([8.0 - 10, 9.0 - 12, 8.8 - 11])
    assert r.value == pytest.approx(d.mean()) and r.ci == pytest.approx(_t_interval(d)) and r.held
    (r,) = _check(
        "controller=follower_stopper:speed_std_mps<=controller=pi_saturation", _open_road()
    )
    d = np.array([8.0 - 7.0, 9.0 - 12.0, 8.8 - 9.9])  # the 0 % sessions are nobody's controller
    assert r.line == "" and r.n == 3 and r.value == pytest.approx(d.mean())
    assert r.ci == pytest.approx(_t_interval(d)) and not r.held
    (r,) = _check(
        "controller=follower_stopper:speed_std_mps<=controller=pi_saturation:+5", _open_road()
    )
    assert r.held and r.expectation.bound == 5.0 and not r.expectation.relative


def test_a_failed_session_fails_its_line_and_no_other():
    results = {r.line: r for r in _check("0.2:speed_std_mps<=0:-1%", _open_road("failed"))}
    pi = results["condition=automated, controller=pi_saturation"]
    assert not pi.held and pi.failed == 1 and pi.n == 2
    assert "1 of the 6 sessions of the group and its baseline failed" in pi.text
    assert results["condition=automated, controller=follower_stopper"].held
    (r,) = _check(
        "controller=follower_stopper:speed_std_mps<=controller=pi_saturation:+5",
        _open_road("failed"),
    )
    assert not r.held and r.failed == 1


def test_a_controllers_mean_is_of_its_sessions_above_zero(tmp_path):
    _open_road().to_csv(tmp_path / "metrics.csv", index=False)
    e = parse_expect(
        "controller=follower_stopper:speed_std_mps<=9", OPEN_ROAD_GROUPS, ["speed_std_mps"]
    )
    (r,) = check([e], tmp_path / "metrics.csv")
    assert r.n == 3 and r.value == pytest.approx(np.mean([8.0, 9.0, 8.8])) and r.held


def _ring() -> pd.DataFrame:
    rows = [
        (1, "idm", 2.0, "ok"),
        (2, "automated", 1.0, "ok"),
        (1, "automated", 1.4, "ok"),
        (3, "automated", 1.2, "ok"),
        (1, "haptic", 1.5, "ok"),
        (3, "haptic", 1.1, "ok"),
        (2, "haptic", 1.3, "ok"),
    ]
    return pd.DataFrame(
        rows, columns=["participant", "condition", "platoon_speed_std_mps", "status"]
    )


RING_GROUPS = {group_key(c): "condition" for c in ("idm", "haptic", "automated")}


def test_the_ring_pairs_participants_and_sets_each_against_idms_one_session():
    (r,) = _check("automated:platoon_speed_std_mps<haptic", _ring(), False, RING_GROUPS)
    d = np.array([1.4 - 1.5, 1.0 - 1.3, 1.2 - 1.1])  # participant by participant
    assert r.value == pytest.approx(d.mean()) and r.ci == pytest.approx(_t_interval(d))
    assert "(by participant)" in r.text and not r.held
    (r,) = _check("automated:platoon_speed_std_mps<=idm:-10%", _ring(), False, RING_GROUPS)
    rel = np.array([1.0, 1.4, 1.2]) / 2.0 - 1
    assert r.value == pytest.approx(rel.mean()) and r.ci == pytest.approx(_t_interval(rel))
    assert r.held and "each against idm's one session" in r.text
    one = _ring().query("participant == 1")
    (r,) = _check("automated:platoon_speed_std_mps<=idm", one, False, RING_GROUPS)
    assert r.n == 1 and r.ci is not None and np.isnan(r.ci[0]) and not r.held  # no interval


@pytest.mark.parametrize(
    "text, needle",
    [
        ("0.2:speed_std_mps<=0.2:-1%", "is not another share of the study than '0.2'"),
        ("automated:speed_std_mps<=share=0", "is not another condition of the study"),
        ("0.2:speed_std_mps<=controller=idm", "is not one of this study's groups"),
        ("0:speed_std_mps>=0.2:+0%", "share 0 is a baseline, not a group to check"),
        ("0.2:speed_std_mps<=0:-ten%", "the change '-ten%' is not a finite number"),
        ("0.2:speed_std_mps<=0:1e999%", "is not a finite number"),
    ],
)
def test_a_bad_baseline_is_one_line(text, needle):
    with pytest.raises(ValueError, match=None) as err:
        parse_expect(text, OPEN_ROAD_GROUPS, ["speed_std_mps"])
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "text, baseline, bound, relative",
    [
        ("0.2:speed_std_mps <= 0:-10%", "0", -0.10, True),
        ("0.2:speed_std_mps<=share=0", "0", 0.0, False),
        ("share=0.2:speed_std_mps>=0:+0.5", "0", 0.5, False),
        ("automated:speed_std_mps<=8", None, 8.0, False),
        (
            "controller=follower_stopper:speed_std_mps<=controller=pi_saturation:+2.5%",
            "pi_saturation",
            0.025,
            True,
        ),
    ],
)
def test_the_grammar(text, baseline, bound, relative):
    e = parse_expect(text, OPEN_ROAD_GROUPS, ["speed_std_mps"])
    assert (e.baseline, e.relative) == (baseline, relative) and e.bound == pytest.approx(bound)


def test_a_grid_of_a_controller_key_pairs_each_value_with_the_one_zero_baseline():
    """A key that does not act at 0 % (``controller.u_mps``): each value a line of its
    own, each paired with the 0 % sessions (which have no value for it)."""
    t = _open_road().query("controller == 'follower_stopper'").copy()
    t["controller.u_mps"] = np.where(t["penetration"] > 0, 20.0, np.nan)
    other = t[t["penetration"] > 0].assign(
        **{"controller.u_mps": 30.0, "speed_std_mps": [11.0, 13.0, 12.0]}
    )
    table = pd.concat([t, other], ignore_index=True)
    e = parse_expect("0.2:speed_std_mps<=0:+0%", OPEN_ROAD_GROUPS, ["speed_std_mps"])
    results = {r.line: r for r in check_change(e, table, True, ["controller.u_mps"])}
    assert set(results) == {
        "condition=automated, controller=follower_stopper, controller.u_mps=20",
        "condition=automated, controller=follower_stopper, controller.u_mps=30",
    }
    at_30 = results["condition=automated, controller=follower_stopper, controller.u_mps=30"]
    rel = np.array([11.0 / 11, 13.0 / 10, 12.0 / 12]) - 1  # seeds 3, 1, 2 against 0 %
    assert at_30.n == 3 and at_30.value == pytest.approx(rel.mean()) and not at_30.held
    assert results["condition=automated, controller=follower_stopper, controller.u_mps=20"].held
