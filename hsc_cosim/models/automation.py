"""The automation of one slot: the gap sensor (radar), the target-speed law under its
safety layer, and the pedal targets of the pedal controller (paper eq. 1-3).
"""

from __future__ import annotations

import math

from hsc_cosim.models import driver as drv
from hsc_cosim.models.controllers import (
    ADAPTIVE_FOLLOWER_STOPPER,
    HEADWAY_FOLLOWER_STOPPER,
    PI_SATURATION,
    PLUGIN,
    mean_speed_update,
    pi_saturation_speed,
    safe_speed,
)
from hsc_cosim.models.follower_stopper import follower_stopper_speed
from hsc_cosim.models.kernels import njit
from hsc_cosim.models.pedal_controller import ACCELERATE, BRAKE, pedal_mode
from hsc_cosim.models.pid import pid_update
from hsc_cosim.models.slots import FAILED_SENSOR_GAP_M


@njit(cache=True)
def target_speed(s, gap_m, leader_speed_mps, u_mps, c, new_step) -> float:
    """``v_cmd`` of slot ``s``'s law (``controller.kind``), under the safety layer.

    The car's mean speed is updated every sub-step; the PI with saturation's recursion
    once per SUMO step (``new_step``: its first sub-step), so its integral action does
    not depend on the sub-step; ``U`` is the road's (``u_mps``)
    except for the adaptive FollowerStopper (mean speed + ``u_margin_mps``, at most
    the road's); a plugin's command is what its law left in ``law_cmd_mps``
    (:mod:`hsc_cosim.models.plugins`). With ``safety_decel_mps2`` above 0 the command never exceeds
    :func:`hsc_cosim.models.controllers.safe_speed` for the sensed gap; each time the cap
    starts to bind counts one intervention (``safety_interventions``).
    """
    v = s.speed_mps
    s.mean_speed_mps = mean_speed_update(s.mean_speed_mps, v, c.dt_s, c.window_s)
    if c.law == PLUGIN:  # a user's law, called from Python before the sub-steps
        cmd = s.law_cmd_mps
    elif c.law == PI_SATURATION:
        if new_step:
            g_l, g_u, catch, gamma, safe_gap = c.pi
            cmd = pi_saturation_speed(
                gap_m,
                v,
                leader_speed_mps,
                s.mean_speed_mps,
                s.law_cmd_mps,
                g_l,
                g_u,
                catch,
                gamma,
                safe_gap,
            )
            s.law_cmd_mps = min(cmd, u_mps)
        cmd = s.law_cmd_mps
    else:
        u = u_mps
        if c.law == ADAPTIVE_FOLLOWER_STOPPER:
            u = min(max(s.mean_speed_mps + c.u_margin_mps, 0.1), u_mps)
        headway = c.headway_s if c.law == HEADWAY_FOLLOWER_STOPPER else 0.0
        cmd = follower_stopper_speed(gap_m, v, leader_speed_mps, u, c.dx0_m, c.d_mps2, headway)
    decel, reaction, min_gap = c.safety
    if decel > 0.0:
        cap = safe_speed(gap_m, leader_speed_mps, decel, reaction, min_gap)
        capped = cap < cmd
        if capped and not s.safety_capped:
            s.safety_interventions += 1
        s.safety_capped = capped
        cmd = min(cmd, cap)
    return cmd


@njit(cache=True)
def controller_targets(
    s, gap_m, leader_speed_mps, failed, u_mps, c, new_step=True
) -> tuple[float, float]:
    """Target ``(accelerator, brake)`` of slot ``s``: the target-speed law and eq. 3.

    ``v_cmd`` of the scenario's law (:func:`target_speed`) from the sensed gap (1000 m
    once ``failed``), then the accelerate / coast / brake selection of eq. 3 with its two
    PIDs: the accelerator PID on ``v_cmd - v``, the brake PID on the overspeed
    ``v - v_cmd``, gains as printed (the brake PID's ``Ki`` negative). A PID whose mode
    becomes inactive is reset, so each press starts from the proportional action. Sets
    ``sensed_gap_m``, ``v_cmd_mps``.
    """
    v = s.speed_mps
    seen = FAILED_SENSOR_GAP_M if failed else gap_m
    v_cmd = target_speed(s, seen, leader_speed_mps, u_mps, c, new_step)
    error = v_cmd - v
    mode = pedal_mode(error, c.coast_band_mps)
    if mode != s.mode:
        if s.mode == ACCELERATE:
            s.acc_integral, s.acc_prev = 0.0, math.nan
        elif s.mode == BRAKE:
            s.brk_integral, s.brk_prev = 0.0, math.nan
        s.mode = mode
    s.sensed_gap_m, s.v_cmd_mps = seen, v_cmd
    if mode == ACCELERATE:
        kp, ki, kd = c.acc_pid
        out, s.acc_integral = pid_update(error, c.dt_s, kp, ki, kd, s.acc_integral, s.acc_prev)
        s.acc_prev = error
        return out, 0.0
    if mode == BRAKE:
        kp, ki, kd = c.brk_pid
        out, s.brk_integral = pid_update(-error, c.dt_s, kp, ki, kd, s.brk_integral, s.brk_prev)
        s.brk_prev = -error
        return 0.0, out
    return 0.0, 0.0


@njit(cache=True)
def radar(s, noise, used, block, gap_m, leader_speed_mps, c) -> tuple[float, float]:
    """What slot ``s``'s gap sensor reads: ``(gap, leader speed)`` (``scenario.sensor``).

    A new reading every ``every`` sub-steps, the truth plus independent normal errors
    of the range and of the range rate (a radar's measurement noise and cycle; typical
    automotive radars: range ±0.1-0.4 m, speed ±0.03-0.12 m/s, 5-20 readings a second,
    3GPP TR 22.837 table 5.28.6-1), held in between. An ideal sensor (no errors, every
    sub-step) reads the truth.
    """
    range_sd, rate_sd, every = c.sensor
    if every == 1 and range_sd == 0.0 and rate_sd == 0.0:
        return gap_m, leader_speed_mps
    if s.radar_wait <= 0:
        s.radar_wait = every
        s.radar_gap_m, s.radar_leader_mps = gap_m, leader_speed_mps
        if range_sd > 0.0:
            s.radar_gap_m += range_sd * drv.noise_step(noise, used, block, drv.RANGE, c)
        if rate_sd > 0.0:
            s.radar_leader_mps += rate_sd * drv.noise_step(noise, used, block, drv.RANGE_RATE, c)
    s.radar_wait -= 1
    return s.radar_gap_m, s.radar_leader_mps
