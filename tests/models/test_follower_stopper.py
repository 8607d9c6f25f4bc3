"""FollowerStopper (paper eq. 1-2, Stern et al. 2018)."""

import numpy as np
import pytest

from hsc_cosim.models.follower_stopper import follower_stopper_speed
from hsc_cosim.scenario.controllers import FOLLOWER_STOPPER_D_MPS2 as D_MPS2
from hsc_cosim.scenario.controllers import FOLLOWER_STOPPER_DX0_M as DX0_M

U = 7.0


def test_bands_with_no_closing_speed():
    v = 4.0
    assert follower_stopper_speed(4.0, v, v, U) == 0.0
    assert follower_stopper_speed(4.5, v, v, U) == 0.0
    # middle of the first ramp: half of r = v_lead
    assert follower_stopper_speed(0.5 * (4.5 + 5.25), v, v, U) == pytest.approx(2.0)
    assert follower_stopper_speed(5.25, v, v, U) == pytest.approx(v)
    # middle of the second ramp: halfway from r to U
    assert follower_stopper_speed(5.625, v, v, U) == pytest.approx(5.5)
    assert follower_stopper_speed(6.0, v, v, U) == pytest.approx(U)
    assert follower_stopper_speed(50.0, v, v, U) == U


def test_ramps_use_clipped_leader_speed_not_own_speed():
    # Stern et al.: r = min(max(v_lead, 0), U); the ego's own speed only enters dv_
    a = follower_stopper_speed(5.25, 3.0, 3.0, U)
    b = follower_stopper_speed(5.25 + 0.5 * 1.0**2 / 1.0, 4.0, 3.0, U)  # closing at 1 m/s
    assert a == pytest.approx(3.0)
    assert b == pytest.approx(3.0)
    assert follower_stopper_speed(5.25, 2.0, 9.0, U) == pytest.approx(U)  # r clipped to U
    assert follower_stopper_speed(5.0, 2.0, -1.0, U) == 0.0  # r clipped to 0


def test_closing_speed_widens_thresholds():
    dv = 3.0  # ego 3 m/s faster than its leader
    dx1 = DX0_M[0] + dv**2 / (2 * 1.5)
    dx3 = DX0_M[2] + dv**2 / (2 * 0.5)
    assert follower_stopper_speed(dx1 - 1e-9, 6.0, 3.0, U) == 0.0
    assert follower_stopper_speed(dx3 + 1e-9, 6.0, 3.0, U) == U
    # an opening gap (leader faster) does not move the thresholds
    assert follower_stopper_speed(6.0 + 1e-9, 2.0, 5.0, U) == U


@pytest.mark.parametrize("v, v_lead", [(4.0, 4.0), (6.0, 3.0), (7.0, 0.0), (1.0, 6.0)])
def test_continuous_at_every_threshold(v, v_lead):
    dv = min(v_lead - v, 0.0)
    for dx0, d in zip(DX0_M, (1.5, 1.0, 0.5), strict=True):
        thr = dx0 + dv**2 / (2 * d)
        below = follower_stopper_speed(thr - 1e-7, v, v_lead, U)
        above = follower_stopper_speed(thr + 1e-7, v, v_lead, U)
        assert abs(above - below) < 1e-5


def test_bounded_and_monotone_in_gap():
    rng = np.random.default_rng(0)
    gaps = np.linspace(0.0, 40.0, 2001)
    for _ in range(200):
        v, v_lead = rng.uniform(-1.0, 10.0, 2)
        # every argument given: numba's default-argument path costs ~25 us per call
        out = np.array([follower_stopper_speed(g, v, v_lead, U, DX0_M, D_MPS2, 0.0) for g in gaps])
        assert out.min() >= 0.0
        assert out.max() <= U
        assert np.all(np.diff(out) >= -1e-12)


def test_headway_extension_shifts_every_threshold_by_h_v():
    """0 is the paper's eq. 2; with ``headway_s`` the curve moves out by ``h v``."""
    v, h = 30.0, 1.2
    for gap in (3.0, 4.8, 5.5, 5.9, 7.0):
        ref = follower_stopper_speed(gap, v, v, 33.0)
        assert follower_stopper_speed(gap, v, v, 33.0, headway_s=0.0) == ref
        assert follower_stopper_speed(gap + h * v, v, v, 33.0, headway_s=h) == pytest.approx(ref)
