"""Accelerator pedal mechanics with stiffness feedback (paper eq. 4 and 5).

Interpretation of the paper's units (docs/reading-the-paper.md): the pedal position ``S``
is the pedal **angle** in rad (0 = released, ``travel_rad`` = floor); the passive
stiffness ``K`` is in N/rad, so eq. 5 gives the pedal's force on the foot in N (a force at
the foot plate, per radian of rotation); the feedback gains ``K_h`` are in N/rad², so
``K_h (S_p - S_target)`` is a stiffness change in N/rad. The co-simulation's pedal
fraction is ``S / travel_rad``.

The foot acts on the pedal as a neuromuscular admittance around the driver's intended
angle: ``F_foot = F_ff + k_f (S_int - S) - b_f v``, where the feedforward ``F_ff = K S_int``
is the force the driver has learned the passive pedal needs there. With the passive
pedal the pedal settles at ``S_int``; with feedback it settles where foot and pedal
forces balance: a stiff foot overrules the pedal, a compliant foot follows it.
"""

from __future__ import annotations

from hsc_cosim.models.kernels import njit

KH_RELEASE_N_PER_RAD2 = 300.0  # pedal above target: must be released, it stiffens
KH_PRESS_N_PER_RAD2 = 30.0  # pedal below target: must be pressed, it softens

HAPTIC_LAWS = {"builtin": 0, "plugin": 1}
"""The codes of ``haptic.kind`` the kernels dispatch on: eq. 4 compiled, or the target,
stiffness and added force a user's law left in the slot (:mod:`hsc_cosim.models.haptic_laws`)."""

PLUGIN_LAW = HAPTIC_LAWS["plugin"]


@njit(cache=True)
def haptic_stiffness(
    angle_rad: float,
    target_rad: float,
    k_n_per_rad: float,
    kh_release: float = KH_RELEASE_N_PER_RAD2,
    kh_press: float = KH_PRESS_N_PER_RAD2,
    k_min_n_per_rad: float = 1.0,
) -> float:
    """Feedback stiffness ``K_hc = K + K_h (S_p - S_target)`` (paper eq. 4).

    ``K_h`` is ``kh_release`` when the pedal is above its target (``S_p > S_target``)
    and ``kh_press`` otherwise; the result is never below ``k_min_n_per_rad`` > 0.
    """
    error = angle_rad - target_rad
    kh = kh_release if error > 0.0 else kh_press
    return max(k_n_per_rad + kh * error, k_min_n_per_rad)


@njit(cache=True)
def pedal_force_n(
    stiffness_n_per_rad: float, angle_rad: float, rate_radps: float, b: float
) -> float:
    """Spring-damper pedal force ``F = K S_p + b v_p`` (paper eq. 5)."""
    return stiffness_n_per_rad * angle_rad + b * rate_radps


@njit(cache=True)
def pedal_step(
    angle_rad: float,
    rate_radps: float,
    stiffness_n_per_rad: float,
    damping_n_s_per_rad: float,
    inertia_n_s2_per_rad: float,
    foot_force_n: float,
    foot_stiffness_n_per_rad: float,
    foot_damping_n_s_per_rad: float,
    travel_rad: float,
    dt_s: float,
    feedback_force_n: float = 0.0,
) -> tuple[float, float]:
    """Advance pedal plus foot by ``dt_s``; return ``(angle, rate)`` (eq. 5 with the foot).

    The foot contributes ``foot_force_n`` (its force at ``S = 0``, i.e.
    ``F_ff + k_f S_int``) minus ``k_f S + b_f v``; the pedal opposes with eq. 5 plus
    ``feedback_force_n``, a force feedback law's added force at the foot plate (positive
    pushes the foot back, as the spring does; the paper's law adds none). Backward
    Euler in stiffness and damping keeps a stiff foot stable at co-simulation
    sub-steps; the angle is limited by the end stops ``[0, travel_rad]``, where the
    rate is zeroed.
    """
    k = stiffness_n_per_rad + foot_stiffness_n_per_rad
    b = damping_n_s_per_rad + foot_damping_n_s_per_rad
    m = inertia_n_s2_per_rad
    rate = (rate_radps + dt_s / m * (foot_force_n - feedback_force_n - k * angle_rad)) / (
        1.0 + dt_s * b / m + dt_s * dt_s * k / m
    )
    angle = angle_rad + dt_s * rate
    if angle <= 0.0:
        return 0.0, 0.0
    if angle >= travel_rad:
        return travel_rad, 0.0
    return angle, rate
