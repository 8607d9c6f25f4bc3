"""What a chain's slot holds (one record per equipped car) and the scenario's numbers
its kernels read (:class:`Params`), with the kinds of pedal work a slot can do.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hsc_cosim.models import driver as drv
from hsc_cosim.models.haptic_pedal import HAPTIC_LAWS
from hsc_cosim.models.powertrain import lag_gain
from hsc_cosim.scenario.controllers import CONTROLLERS

FAILED_SENSOR_GAP_M = 1000.0  # paper section III: the silent failure's gap reading


AUTOMATED, DRIVER, SUPERVISED, EXTERNAL = 0, 1, 2, 3


SLOT_KINDS = {
    "automated": AUTOMATED,
    "driver": DRIVER,
    "supervised": SUPERVISED,
    "external": EXTERNAL,
}


BLOCK = 4096  # normal draws per noise block


SIGNALS = (
    "speed_mps",
    "drive_force_n",
    "brake_force_n",
    "accel_mps2",
    "accelerator",
    "brake",
    "accelerator_target",
    "brake_target",
    "v_cmd_mps",
    "sensed_gap_m",
    "accelerator_stiffness_n_per_rad",
    "accelerator_force_n",
    "brake_pedal_force_n",
    "driver_brake",
    "accelerator_feedback_force_n",
)


SLOT = np.dtype(
    [("kind", "i8"), ("active", "?"), ("haptic", "?"), ("controller", "?")]
    + [(name, "f8") for name in SIGNALS]
    + [
        ("mode", "i8"),
        ("acc_integral", "f8"),
        ("acc_prev", "f8"),
        ("brk_integral", "f8"),
        ("brk_prev", "f8"),
    ]
    + [
        ("k", "i8"),
        ("nbuf", "i8"),
        ("desired_speed_mps", "f8"),
        ("min_desired_speed_mps", "f8"),
        ("own_desired_speed_mps", "f8"),
        ("v_prev", "f8"),
        ("accel_felt_mps2", "f8"),
        ("intervening", "?"),
        ("on_brake", "?"),
        ("switch_left_s", "f8"),
        ("acc_angle_rad", "f8"),
        ("acc_rate_radps", "f8"),
        ("brk_angle_rad", "f8"),
        ("brk_rate_radps", "f8"),
        ("foot_b_acc", "f8"),
        ("foot_b_brk", "f8"),
        ("haptic_cue", "f8"),
    ]
    + [("detected_s", "f8"), ("intervene_s", "f8"), ("intervened", "?")]
    + [
        ("mean_speed_mps", "f8"),
        ("law_cmd_mps", "f8"),
        ("safety_interventions", "i8"),
        ("safety_capped", "?"),
    ]
    + [("radar_gap_m", "f8"), ("radar_leader_mps", "f8"), ("radar_wait", "i8")]
    + [("held_accel_mps2", "f8")]
    + [("haptic_target", "f8"), ("haptic_stiffness_n_per_rad", "f8"), ("haptic_force_n", "f8")]
    + [(name, "f8") for name in drv.PARAMETERS]
)
"""One equipped car's record: chain signals, controller and driver memory, participant."""


class Params(NamedTuple):
    """The chain's constants (controller, pedals, driver model), SI units."""

    dt_s: float
    law: int
    dx0_m: tuple[float, float, float]
    d_mps2: tuple[float, float, float]
    headway_s: float
    window_s: float
    u_margin_mps: float
    pi: tuple[float, float, float, float, float]
    safety: tuple[float, float, float]
    coast_band_mps: float
    acc_pid: tuple[float, float, float]
    brk_pid: tuple[float, float, float]
    servo_gain: float
    k_acc: float
    b_acc: float
    k_brk: float
    b_brk: float
    inertia: float
    travel: float
    kh_release: float
    kh_press: float
    k_min: float
    haptic_law: int
    speed_error_inv_ttc: float
    idm_delta: float
    stiffness_jnd: float
    pedal_switch_s: float
    looming_braking: bool
    haptic_foot_stays: bool
    brake_for_leader_only: bool
    cue_learning: bool
    cue_recovery_rate_per_s: float
    foot_damping_ratio: float
    ou_phi: tuple[float, float, float, float, float, float]
    ou_q: tuple[float, float, float, float, float, float]
    sensor: tuple[float, float, int]


def params_of(scn) -> Params:
    """The :class:`Params` of a ring or highway scenario."""
    c, p, d = scn.controller, scn.pedals, scn.driver
    dt = scn.step_length_s / scn.substeps
    corr = (
        d.noise_correlation_s,
        d.noise_correlation_s,
        d.attention_correlation_s,
        d.pedal_noise_correlation_s,
    )
    phi = (*(math.exp(-dt / x) for x in corr), 0.0, 0.0)  # the radar's errors: white
    r = scn.sensor
    return Params(
        dt,
        CONTROLLERS[c.kind].code,
        tuple(c.dx0_m),
        tuple(c.d_mps2),
        c.headway_s,
        c.window_s,
        c.u_margin_mps,
        (*c.pi_gaps_m, c.pi_catch_mps, c.pi_gamma_m, c.pi_safe_gap_m),
        (c.safety_decel_mps2, c.safety_reaction_s, c.safety_min_gap_m),
        c.coast_band_mps,
        (c.accel_pid.kp, c.accel_pid.ki, c.accel_pid.kd),
        (c.brake_pid.kp, c.brake_pid.ki, c.brake_pid.kd),
        lag_gain.py_func(dt, c.pedal_servo_tau_s),
        p.accelerator_stiffness_n_per_rad,
        p.accelerator_damping_n_s_per_rad,
        p.brake_stiffness_n_per_rad,
        p.brake_damping_n_s_per_rad,
        p.inertia_n_s2_per_rad,
        p.travel_rad,
        p.kh_release_n_per_rad2,
        p.kh_press_n_per_rad2,
        p.min_stiffness_n_per_rad,
        HAPTIC_LAWS[scn.haptic.kind],
        d.speed_error_inv_ttc,
        d.idm_delta,
        d.stiffness_jnd,
        d.pedal_switch_s,
        d.looming_braking,
        d.haptic_foot_stays,
        d.brake_for_leader_only,
        d.cue_learning,
        d.cue_recovery_rate_per_s,
        d.foot_damping_ratio,
        phi,
        tuple(math.sqrt(1.0 - x * x) for x in phi),
        (r.range_noise_m, r.range_rate_noise_mps, r.every(dt)),
    )
