"""Stern et al. (2018) FollowerStopper target speed, as used by the paper (eq. 1-2)."""

from __future__ import annotations

from hsc_cosim.models.kernels import njit
from hsc_cosim.scenario.controllers import FOLLOWER_STOPPER_D_MPS2, FOLLOWER_STOPPER_DX0_M


@njit(cache=True)
def follower_stopper_speed(
    gap_m: float,
    speed_mps: float,
    leader_speed_mps: float,
    u_mps: float,
    dx0_m: tuple[float, float, float] = FOLLOWER_STOPPER_DX0_M,
    d_mps2: tuple[float, float, float] = FOLLOWER_STOPPER_D_MPS2,
    headway_s: float = 0.0,
) -> float:
    """Target speed ``v_cmd`` of the FollowerStopper (paper eq. 1 and 2).

    Parameters
    ----------
    gap_m : float
        Bumper-to-bumper gap ``Δx`` to the leader.
    speed_mps : float
        Ego speed, used only for the closing speed ``Δv_``.
    leader_speed_mps : float
        Leader speed ``v_lead``.
    u_mps : float
        ``U``, the maximum speed on the road.
    dx0_m, d_mps2 : tuple of float
        ``Δx_k^0`` and ``d_k`` for k = 1, 2, 3 (paper values by default).
    headway_s : float
        Our extension for open roads, not in the paper or Stern et al.: every threshold
        grows by ``headway_s * v``, so the gaps scale with speed. 0 (default) is eq. 2.

    Returns
    -------
    float
        ``v_cmd`` in m/s, in ``[0, U]``.

    Notes
    -----
    Eq. 2: ``Δx_k = Δx_k^0 + Δv_**2 / (2 d_k)`` with ``Δv_ = min(v_lead - v, 0)``.
    Eq. 1 with ``r = min(max(v_lead, 0), U)`` in the two ramps, as Stern et al.
    (docs/reading-the-paper.md): ``0`` below ``Δx_1``, ``r (Δx-Δx_1)/(Δx_2-Δx_1)`` up to ``Δx_2``,
    ``r + (U-r)(Δx-Δx_2)/(Δx_3-Δx_2)`` up to ``Δx_3``, ``U`` beyond. This makes
    ``v_cmd`` continuous in the gap at every threshold.
    """
    dv_neg = min(leader_speed_mps - speed_mps, 0.0)
    half_dv2 = 0.5 * dv_neg * dv_neg
    dx1 = dx0_m[0] + half_dv2 / d_mps2[0]
    dx2 = dx0_m[1] + half_dv2 / d_mps2[1]
    dx3 = dx0_m[2] + half_dv2 / d_mps2[2]
    if headway_s > 0.0:
        extra = headway_s * max(speed_mps, 0.0)
        dx1, dx2, dx3 = dx1 + extra, dx2 + extra, dx3 + extra
    if gap_m <= dx1:
        return 0.0
    r = min(max(leader_speed_mps, 0.0), u_mps)
    if gap_m <= dx2:
        return r * (gap_m - dx1) / (dx2 - dx1)
    if gap_m <= dx3:
        return r + (u_mps - r) * (gap_m - dx2) / (dx3 - dx2)
    return u_mps
