"""Statistics against independent computations, and the comparison table."""

import math

import numpy as np
import pandas as pd
import pytest
from hsc_cosim.analysis.stats import comparisons, holm, mcnemar, paired_t
from scipy import stats as sps


def test_paired_t_matches_scipy_and_a_hand_computation():
    rng = np.random.default_rng(0)
    a = rng.normal(2.0, 1.0, 24)
    b = a - rng.normal(0.5, 0.7, 24)
    res = paired_t(a, b)
    ref = sps.ttest_rel(a, b)
    assert res.statistic == pytest.approx(ref.statistic)
    assert res.pvalue == pytest.approx(ref.pvalue)
    d = a - b
    assert res.statistic == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(d.size)))
    assert res.n == 24


def test_paired_t_drops_missing_pairs_and_degenerate_cases():
    res = paired_t([1.0, 2.0, np.nan, 4.0], [0.5, 1.0, 3.0, 3.9])
    ref = sps.ttest_rel([1.0, 2.0, 4.0], [0.5, 1.0, 3.9])
    assert res.n == 3 and res.statistic == pytest.approx(ref.statistic)
    same = paired_t([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert (same.statistic, same.pvalue) == (0.0, 1.0)
    shifted = paired_t([2.0, 3.0, 4.0], [1.0, 2.0, 3.0])  # no spread: undefined, not "p = 0"
    assert np.isnan(shifted.statistic) and np.isnan(shifted.pvalue) and shifted.n == 3


def pairs(b: int, c: int, both: int = 0, neither: int = 0) -> tuple[list[bool], list[bool]]:
    """Event sequences with ``b`` (A only), ``c`` (B only), concordant pairs."""
    a = [True] * b + [False] * c + [True] * both + [False] * neither
    bb = [False] * b + [True] * c + [True] * both + [False] * neither
    return a, bb


@pytest.mark.parametrize(
    ("b", "c", "chi2", "p"),
    [
        # the paper's own values (section IV), reproduced from 24 participants
        (7, 0, 5.142857, 0.02334),  # jam not dissipated, manual vs haptic: 9 vs 2
        (9, 0, 7.111111, 0.007661),  # manual vs automated: 9 vs 0
        (2, 0, 0.5, 0.4795),  # haptic vs automated: 2 vs 0
        (0, 5, 3.2, 0.073638),  # collisions, haptic vs automated: 0 vs 5
    ],
)
def test_mcnemar_reproduces_the_papers_values(b, c, chi2, p):
    a, bb = pairs(b, c, both=0, neither=24 - b - c)
    res = mcnemar(a, bb)
    assert res.statistic == pytest.approx(chi2, rel=1e-5)
    assert res.pvalue == pytest.approx(p, rel=1e-3)


def test_mcnemar_worked_example_and_no_discordance():
    # worked example: b = 10, c = 4: (|10 - 4| - 1)^2 / 14 = 25 / 14
    a, bb = pairs(10, 4, both=20, neither=30)
    res = mcnemar(a, bb)
    assert res.statistic == pytest.approx(25 / 14)
    assert res.pvalue == pytest.approx(sps.chi2.sf(25 / 14, 1))
    none = mcnemar(*pairs(0, 0, both=3, neither=3))  # no discordant pair: undefined
    assert math.isnan(none.statistic) and math.isnan(none.pvalue) and none.diff == 0.0
    adjusted = holm([0.01, none.pvalue, 0.04])  # not one of the tests Holm counts
    assert math.isnan(adjusted[1]) and adjusted[0] == pytest.approx(0.02)


def test_bounded_intervals_and_kaplan_meier():
    from hsc_cosim.analysis.stats import kaplan_meier, mean_ci

    lo, hi = mean_ci([0.0, 0.0, 0.627], metric="stop_and_go_share")  # t: [-0.69, 1.11]
    assert lo == 0.0 and hi == 1.0
    lo, hi = mean_ci([0.5, 0.9, 21.4], metric="reaction_time_s")
    assert lo == 0.0 and hi > 30
    assert mean_ci([0.5, 0.9, 21.4])[0] < 0  # unbounded: Student's t as it is
    # Kaplan-Meier: 4 jams, ends at 10 and 30, two censored at 20 and 40
    t, surv = kaplan_meier([10, 20, 30, 40], [False, True, False, True])
    assert t.tolist() == [0, 10, 30] and surv == pytest.approx([1, 0.75, 0.375])


def test_comparisons_cover_the_papers_tests():
    rows = []
    for k in range(1, 7):
        for c, shift in (("manual", 1.0), ("haptic", 0.5), ("automated", 0.0)):
            rows.append(
                {
                    "participant": k,
                    "condition": c,
                    "ego_speed_std_mps": shift + 0.1 * k * (1 + shift),
                    "braking_instances": int(10 * shift) + k % (2 + int(2 * shift)),
                    "platoon_speed_std_mps": shift + 0.05 * k * (2 - shift),
                    "jam_lifetime_s": 400 * shift + k * (3 - 2 * shift),
                    "throughput_veh_per_min": 20 - shift + 0.01 * k * (1 + shift),
                    "min_gap_after_failure_m": None if c == "manual" else 5 * shift + k * shift,
                    "jam_dissipated": not (c == "manual" and k <= 3),
                    "collision_after_failure": (
                        None if c == "manual" else c == "automated" and k < 3
                    ),
                }
            )
    st = comparisons(pd.DataFrame(rows))
    assert len(st) == 5 * 3 + 1 + 3 + 1
    row = st[(st.metric == "jam_not_dissipated") & (st.a == "manual") & (st.b == "automated")]
    assert row["value_a"].item() == 3 and row["statistic"].item() == pytest.approx(4 / 3)
    gap = st[st.metric == "min_gap_after_failure_m"]
    assert gap["n"].item() == 6 and gap["paper_pvalue"].item() == pytest.approx(1e-4)
    undefined = st[st["pvalue"].isna()]  # haptic vs automated: no jam survives either
    assert undefined[["metric", "a", "b"]].values.tolist() == [
        ["jam_not_dissipated", "haptic", "automated"]
    ]
    assert undefined["pvalue_holm"].isna().all() and not undefined["significant"].any()
