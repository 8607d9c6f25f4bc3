"""Target-speed laws for equipped cars besides the FollowerStopper, and their safety layer.

Each is a compiled scalar function; :mod:`hsc_cosim.models.chain` keeps their memory in the
car's slot and picks one by ``controller.kind``:

* ``follower_stopper``: the paper's (eq. 1-2, :mod:`hsc_cosim.models.follower_stopper`), ``U``
  the road's limit (or ``controller.u_mps``);
* ``adaptive_follower_stopper``: the same with ``U`` the car's own mean speed
  (:func:`mean_speed_update`) plus ``u_margin_mps``: it holds about the traffic's mean
  speed and lets its gap float;
* ``headway_follower_stopper``: the FollowerStopper whose thresholds grow with
  ``headway_s * v`` (``controller.headway_s``), ``U`` the limit;
* ``pi_saturation``: Stern et al. (2018)'s PI controller with saturation
  (:func:`pi_saturation_speed`).

Every law sits under one safety layer (:func:`safe_speed`) when
``controller.safety_decel_mps2`` is above 0.

References
----------
R. E. Stern et al., "Dissipation of stop-and-go waves via control of autonomous
vehicles: Field experiments", Transportation Research Part C 89 (2018) 205-221,
section 4.2 (FollowerStopper) and 4.3 (PI with saturation).
"""

from __future__ import annotations

import math

from hsc_cosim.models.kernels import njit
from hsc_cosim.scenario.controllers import CONTROLLERS

ADAPTIVE_FOLLOWER_STOPPER = CONTROLLERS["adaptive_follower_stopper"].code
HEADWAY_FOLLOWER_STOPPER = CONTROLLERS["headway_follower_stopper"].code
PI_SATURATION = CONTROLLERS["pi_saturation"].code
PLUGIN = CONTROLLERS["plugin"].code  # the command a user's law left in the slot


@njit(cache=True)
def mean_speed_update(mean_mps: float, speed_mps: float, dt_s: float, window_s: float) -> float:
    """The car's running mean speed after one more sample ``dt_s`` later.

    An exponentially weighted mean with time constant ``window_s / 2``: it lags the
    speed by ``window_s / 2`` on average, as a box mean over the last ``window_s`` does
    (Stern et al. average over a 38 s box), with one number of memory per car.
    """
    return mean_mps + (speed_mps - mean_mps) * min(2.0 * dt_s / window_s, 1.0)


@njit(cache=True)
def pi_saturation_speed(
    gap_m: float,
    speed_mps: float,
    leader_speed_mps: float,
    mean_speed_mps: float,
    previous_cmd_mps: float,
    g_l_m: float = 7.0,
    g_u_m: float = 30.0,
    v_catch_mps: float = 1.0,
    gamma_m: float = 2.0,
    safe_gap_m: float = 4.0,
) -> float:
    """Stern et al. (2018)'s PI controller with saturation: the next commanded speed.

    ``v_target = U + v_catch * clip((gap - g_l) / (g_u - g_l), 0, 1)`` with ``U`` the
    car's mean speed; ``alpha = clip((gap - gap_s) / gamma, 0, 1)`` with
    ``gap_s = max(2 (v_lead - v), safe_gap)``; ``beta = 1 - alpha / 2``; the command
    ``beta (alpha v_target + (1 - alpha) v_lead) + (1 - beta) v_cmd_prev``: far behind,
    the target blended with the previous command (the integral action); closer than
    ``gap_s``, the leader's speed.
    """
    v_target = mean_speed_mps + v_catch_mps * min(max((gap_m - g_l_m) / (g_u_m - g_l_m), 0.0), 1.0)
    gap_s = max(2.0 * (leader_speed_mps - speed_mps), safe_gap_m)
    alpha = min(max((gap_m - gap_s) / gamma_m, 0.0), 1.0)
    beta = 1.0 - 0.5 * alpha
    cmd = beta * (alpha * v_target + (1.0 - alpha) * leader_speed_mps)
    return max(cmd + (1.0 - beta) * previous_cmd_mps, 0.0)


@njit(cache=True)
def safe_speed(
    gap_m: float, leader_speed_mps: float, decel_mps2: float, reaction_s: float, min_gap_m: float
) -> float:
    """The highest speed from which the car stops behind its leader, whatever it does.

    Both brake at ``decel_mps2``, the car after ``reaction_s``; it must still stand
    ``min_gap_m`` behind: ``v`` solves ``v reaction + v^2 / (2 b) = gap - min_gap +
    v_lead^2 / (2 b)`` (Gipps 1981's safe speed with equal decelerations). 0 when the
    gap is already shorter than ``min_gap_m`` and the leader stands.
    """
    b = decel_mps2
    room = 2.0 * b * (gap_m - min_gap_m) + leader_speed_mps * leader_speed_mps
    if room <= 0.0:
        return 0.0
    br = b * reaction_s
    return max(-br + math.sqrt(br * br + room), 0.0)
