"""One sub-step of a chain's slot, compiled: the automation's targets (:func:`targets`),
then the pedals of the slot's kind and the powertrain (:func:`work`).

:func:`hsc_cosim.models.chain.advance` runs both for every sub-step of every slot in one
call. With a plugin haptic law (:mod:`hsc_cosim.models.haptic_laws`) a sub-step is two
calls over every slot, :func:`automate` and :func:`actuate`, with the law asked from
Python in between: it reads the sub-step's command as the compiled eq. 4 does.
"""

from __future__ import annotations

import math

from hsc_cosim.models import driver as drv
from hsc_cosim.models.automation import controller_targets, radar
from hsc_cosim.models.haptic_pedal import PLUGIN_LAW, haptic_stiffness
from hsc_cosim.models.kernels import njit
from hsc_cosim.models.powertrain import powertrain_step
from hsc_cosim.models.slots import AUTOMATED, BLOCK, DRIVER, EXTERNAL


@njit(cache=True)
def _servo(s, acc_t: float, brk_t: float, c) -> None:
    """Active pedals: first-order lag to the targets (exactly discretised)."""
    s.accelerator += c.servo_gain * (acc_t - s.accelerator)
    s.brake += c.servo_gain * (brk_t - s.brake)
    s.accelerator_force_n = s.brake_pedal_force_n = s.accelerator_stiffness_n_per_rad = math.nan
    s.accelerator_feedback_force_n = math.nan


@njit(cache=True)
def _drive(s, buf, noise, used, block, gap, vl, acc_t, car, c) -> None:
    """A participant perceives, decides and moves the foot (haptic: and feels and learns)."""
    drv.observe(s, buf, noise, used, block, gap, s.speed_mps, vl, c)
    acc_int, brk_int = drv.intended_pedals(s, buf, noise, used, block, car, c)
    if s.haptic:
        drv.feel_stiffness(s, s.accelerator_stiffness_n_per_rad / c.k_acc - 1.0, c)
    drv.actuate(s, acc_int, brk_int, acc_t, c)


@njit(cache=True)
def targets(s, nz, us, blk, gap, vl, failed, u_mps, c, new_step) -> tuple[float, float]:
    """The automation's ``(accelerator, brake)`` targets of slot ``s`` (none without a
    controller): its sensor, its law and eq. 3."""
    if s.controller:
        sensed, sensed_vl = radar(s, nz, us, blk, gap, vl, c)
        return controller_targets(s, sensed, sensed_vl, failed, u_mps, c, new_step)
    return 0.0, 0.0


@njit(cache=True)
def work(s, buf, nz, us, blk, gap, vl, acc_t, brk_t, ext_acc, ext_brk, t, car, c) -> float:
    """One sub-step of slot ``s``'s pedals (its kind's) and powertrain from the targets;
    returns the gap propagated over it."""
    plugin = s.haptic and c.haptic_law == PLUGIN_LAW
    if s.kind == AUTOMATED:
        _servo(s, acc_t, brk_t, c)
    elif s.kind == EXTERNAL:
        s.accelerator, s.brake = ext_acc, ext_brk
        s.accelerator_stiffness_n_per_rad = c.k_acc
        s.accelerator_feedback_force_n = 0.0
        if plugin:  # what a user's law left in the slot, sent to the pedal
            s.accelerator_stiffness_n_per_rad = s.haptic_stiffness_n_per_rad
            s.accelerator_feedback_force_n = s.haptic_force_n
        elif s.haptic:
            s.accelerator_stiffness_n_per_rad = haptic_stiffness(
                s.accelerator * c.travel,
                acc_t * c.travel,
                c.k_acc,
                c.kh_release,
                c.kh_press,
                c.k_min,
            )
    elif s.kind == DRIVER or s.intervened:
        _drive(s, buf, nz, us, blk, gap, vl, acc_t, car, c)
    else:  # SUPERVISED: the automation drives, the driver watches
        drv.observe(s, buf, nz, us, blk, gap, s.speed_mps, vl, c)
        if math.isnan(s.detected_s) and drv.hazard(s, buf):
            s.detected_s = t
            s.intervene_s = t + s.takeover_time_s * math.exp(s.attention_drift * nz[drv.ATTENTION])
        if t >= s.intervene_s:
            s.intervened = s.intervening = s.on_brake = True
        _servo(s, acc_t, brk_t, c)
        s.driver_brake = 0.0
    s.accelerator_target, s.brake_target = acc_t, brk_t
    if plugin:  # the pedal is told the law's target
        s.accelerator_target = s.haptic_target
    s.speed_mps, s.drive_force_n, s.brake_force_n, s.accel_mps2 = powertrain_step(
        car, s.speed_mps, s.drive_force_n, s.brake_force_n, s.accelerator, s.brake, c.dt_s
    )
    return gap + (vl - s.speed_mps) * c.dt_s


@njit(cache=True)
def low_noise(us, reserve) -> bool:
    """Whether a noise block of a slot has fewer than ``reserve`` unused draws."""
    for j in range(us.shape[0]):
        if us[j] > BLOCK - reserve:
            return True
    return False


@njit(cache=True)
def automate(slots, noise, used, blocks, gap_m, leader_speed_mps, failed, u_mps, c, new_step):
    """The first half of one sub-step with a plugin haptic law: every active slot's
    targets (``accelerator_target``, ``brake_target``), before the law is asked."""
    for i in range(slots.shape[0]):
        s = slots[i]
        if s.active:
            s.accelerator_target, s.brake_target = targets(
                s,
                noise[i],
                used[i],
                blocks[i],
                gap_m[i],
                leader_speed_mps[i],
                failed[i],
                u_mps[i],
                c,
                new_step,
            )


@njit(cache=True)
def actuate(slots, delay, noise, used, blocks, gap_m, leader_speed_mps, ext, t_s, reserve, car, c):
    """The second half: every active slot's pedals and powertrain from its targets and
    the law's answer; ``gap_m`` propagated in place; whether the noise needs a refill."""
    refill = False
    for i in range(slots.shape[0]):
        s = slots[i]
        if not s.active:
            continue
        gap_m[i] = work(
            s,
            delay[i],
            noise[i],
            used[i],
            blocks[i],
            gap_m[i],
            leader_speed_mps[i],
            s.accelerator_target,
            s.brake_target,
            ext[i, 0],
            ext[i, 1],
            t_s,
            car,
            c,
        )
        refill = low_noise(used[i], reserve) or refill
    return refill
