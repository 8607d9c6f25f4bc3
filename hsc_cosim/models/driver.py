"""Synthetic human drivers and the participant population.

A driver perceives gap, closing speed and own speed with a reaction delay and slowly
varying estimation errors (Treiber, Kesting & Helbing 2006, the Human Driver Model),
extrapolates the delayed gap over part of the delay (temporal anticipation), chooses an
intended acceleration with a personal IDM (Treiber, Hennecke & Helbing 2000) and turns it
into intended pedal positions with an internal model of the car
(:func:`hsc_cosim.models.powertrain.pedals_for_accel`), plus motor noise. The foot moves the
pedals as a neuromuscular admittance (:func:`actuate`).

Within a session people vary: the estimation errors, the pedal noise and the attention
(which scales the reaction delay) are Ornstein-Uhlenbeck processes driven by blocks of
normal draws from the car's generator. Between people, the parameters are drawn by
:func:`participant`.

The per-sub-step functions are compiled (numba) and act on one car's slot of
:class:`hsc_cosim.models.chain.Chain`: ``s`` its record
(:data:`hsc_cosim.models.slots.SLOT`), ``buf``
its delay line (gap, own speed, leader speed; 3 x width), ``noise`` / ``used`` /
``block`` its four noise processes (state, draws used, blocks of draws) and ``c`` the
chain's :class:`hsc_cosim.models.slots.Params`.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields

import numpy as np

from hsc_cosim.models.haptic_pedal import PLUGIN_LAW, haptic_stiffness, pedal_step
from hsc_cosim.models.kernels import njit
from hsc_cosim.models.powertrain import pedals_for_accel
from hsc_cosim.scenario.schema import Dist, PopulationConfig


@dataclass(frozen=True, slots=True)
class DriverParams:
    """One participant: the parameters that differ between people (units in the names)."""

    reaction_time_s: float
    takeover_time_s: float
    desired_speed_factor: float
    time_headway_s: float
    min_gap_m: float
    max_accel_mps2: float
    comfort_decel_mps2: float
    anticipation: float
    gap_error_rel: float
    foot_stiffness_n_per_rad: float
    alarm_ttc_s: float
    pedal_noise_frac: float
    attention_drift: float
    cue_learning_rate_per_s: float
    haptic_reaction_s: float
    action_threshold_mps2: float


PARAMETERS: tuple[str, ...] = tuple(f.name for f in fields(DriverParams))


def draw(dist: Dist, seed: int, name: str, k: int) -> float:
    """The ``k``-th (1-based) draw of ``dist`` inside ``[lo, hi]`` (rejection sampling).

    The generator is seeded by ``(seed, crc32(name))``, so a parameter's draws do not
    depend on the other parameters or on how many participants are drawn. A fixed
    distribution (``spread`` 0 or ``lo == hi``) gives ``center``. The scenario's check
    that ``[lo, hi]`` holds at least ``Dist.MIN_MASS`` of the distribution bounds the work.
    """
    if dist.fixed:
        return float(dist.center)
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    accepted = 0
    batch = 64  # the stream is the same whatever the batch: it grows to bound the loop
    while True:
        z = rng.standard_normal(batch)
        x = (
            dist.center * np.exp(dist.spread * z)
            if dist.kind == "lognormal"
            else (dist.center + dist.spread * z)
        )
        ok = x[(x >= dist.lo) & (x <= dist.hi)]
        if accepted + ok.size >= k:
            return float(ok[k - accepted - 1])
        accepted += ok.size
        batch = min(2 * batch, 1 << 20)


def participant(pop: PopulationConfig, k: int, seed: int | None = None) -> DriverParams:
    """Participant ``k`` (1-based) of the population seeded by ``seed`` (default ``pop.seed``)."""
    if k < 1:
        raise ValueError("participants are numbered from 1")
    s = pop.seed if seed is None else seed
    return DriverParams(**{name: draw(getattr(pop, name), s, name, k) for name in PARAMETERS})


@njit(cache=True)
def idm_accel(
    gap_m: float,
    speed_mps: float,
    leader_speed_mps: float,
    desired_speed_mps: float,
    time_headway_s: float,
    min_gap_m: float,
    max_accel_mps2: float,
    comfort_decel_mps2: float,
    delta: float = 4.0,
) -> float:
    """Intelligent Driver Model acceleration (Treiber, Hennecke & Helbing 2000, eq. 1-2).

    ``a [1 - (v/v0)^delta - (s*/s)^2]`` with
    ``s* = s0 + max(0, v T + v (v - v_l) / (2 sqrt(a b)))``; the gap is floored at 0.1 m.
    """
    v = max(speed_mps, 0.0)
    dyn = v * time_headway_s + v * (v - leader_speed_mps) / (
        2.0 * math.sqrt(max_accel_mps2 * comfort_decel_mps2)
    )
    s_star = min_gap_m + max(0.0, dyn)
    free = (v / desired_speed_mps) ** delta
    return max_accel_mps2 * (1.0 - free - (s_star / max(gap_m, 0.1)) ** 2)


GAP_ERROR, SPEED_ERROR, ATTENTION, PEDAL_NOISE = 0, 1, 2, 3  # the noise processes
RANGE, RANGE_RATE = 4, 5  # the gap sensor's errors (hsc_cosim.models.automation.radar), if noisy


@njit(cache=True)
def noise_step(noise, used, block, j: int, c) -> float:
    """Advance unit-variance Ornstein-Uhlenbeck process ``j`` one sub-step (exact update)."""
    x = c.ou_phi[j] * noise[j] + c.ou_q[j] * block[j, used[j]]
    used[j] += 1
    noise[j] = x
    return x


@njit(cache=True)
def delay_s(s, noise) -> float:
    """Current reaction delay: the personal one scaled by the drifting attention."""
    return s.reaction_time_s * math.exp(s.attention_drift * noise[ATTENTION])


@njit(cache=True)
def observe(s, buf, noise, used, block, gap_m, speed_mps, leader_speed_mps, c) -> None:
    """Perceive the true state now (HDM estimation errors) into the delay line."""
    s.k += 1
    i = s.k % s.nbuf
    gap_seen = gap_m * math.exp(s.gap_error_rel * noise_step(noise, used, block, GAP_ERROR, c))
    dv_err = gap_m * c.speed_error_inv_ttc * noise_step(noise, used, block, SPEED_ERROR, c)
    buf[0, i] = gap_seen
    buf[1, i] = speed_mps
    buf[2, i] = leader_speed_mps + dv_err
    noise_step(noise, used, block, ATTENTION, c)
    s.accel_felt_mps2 = (speed_mps - s.v_prev) / c.dt_s
    s.v_prev = speed_mps


@njit(cache=True)
def perceived(s, buf, noise, c) -> tuple[float, float, float]:
    """``(gap, own speed, leader speed)`` as the driver acts on them now.

    The delayed perception, with the gap extrapolated over ``anticipation`` times
    the delay at the delayed closing speed.
    """
    delay = delay_s(s, noise)
    lag = min(round(delay / c.dt_s), s.k, s.nbuf - 1)
    i = (s.k - lag) % s.nbuf
    gap, v, vl = buf[0, i], buf[1, i], buf[2, i]
    gap += s.anticipation * delay * (vl - v)
    return gap, v, max(vl, 0.0)


@njit(cache=True)
def intended_accel(s, buf, noise, c) -> float:
    """The acceleration the driver wants (personal IDM on the perceived state).

    While intervening after a hazard, at least the kinematic deceleration that
    matches the leader's speed within the gap (``dv^2 / 2 s``), never less than the
    comfortable one, until the perceived closing speed is gone.
    """
    gap, v, vl = perceived(s, buf, noise, c)
    a = idm_accel(
        gap,
        v,
        vl,
        s.desired_speed_mps,
        s.time_headway_s,
        s.min_gap_m,
        s.max_accel_mps2,
        s.comfort_decel_mps2,
        c.idm_delta,
    )
    if s.intervening:
        if v <= vl:
            s.intervening = False
        else:
            needed = (v - vl) ** 2 / (2.0 * max(gap, 0.1))
            a = min(a, -max(s.comfort_decel_mps2, 1.5 * needed))
    return a


@njit(cache=True)
def looming(gap_m: float, speed_mps: float, leader_speed_mps: float, ttc_s: float) -> bool:
    """The leader looms: closing in with a time to collision below ``ttc_s``.

    Drivers start braking for a slower vehicle ahead at a time to collision of about
    3-5 s (van der Horst 1990; van der Horst & Hogema 1993); we take each driver's
    ``alarm_ttc_s`` (the same threshold as the supervisor's danger check).
    """
    closing = speed_mps - leader_speed_mps
    return closing > 0.0 and gap_m < ttc_s * closing


@njit(cache=True)
def act_on(s, accel_mps2: float, urgent: bool) -> float:
    """The acceleration the driver acts on: intermittent control.

    Drivers hold their acceleration roughly constant for a while and then jump to a
    new one (Wagner & Lubashevsky 2003, from a car-following experiment; Wagner 2006),
    an intermittent control with noise-driven activation also found in a driving
    simulator (Ando, Lubashevsky, Zgonnikov & Saito 2015). The held acceleration is
    replaced by the wanted one once they differ by more than the personal
    ``action_threshold_mps2`` (the perception errors make the moment noisy), and at
    once when the leader looms or the driver intervenes. A threshold of 0: continuous.
    """
    held = s.held_accel_mps2
    if urgent or math.isnan(held) or abs(accel_mps2 - held) > s.action_threshold_mps2:
        s.held_accel_mps2 = accel_mps2
    return s.held_accel_mps2


@njit(cache=True)
def leader_accel(s, gap_m: float, speed_mps: float, leader_speed_mps: float, c) -> float:
    """The part of the personal IDM's acceleration the leader demands: its interaction
    term, ``a (1 - (s*/s)^2)``, the free-road term left out."""
    a_max = s.max_accel_mps2
    v = max(speed_mps, 0.0)
    dyn = v * s.time_headway_s + v * (v - leader_speed_mps) / (
        2.0 * math.sqrt(a_max * s.comfort_decel_mps2)
    )
    s_star = s.min_gap_m + max(0.0, dyn)
    return a_max * (1.0 - (s_star / max(gap_m, 0.1)) ** 2)


@njit(cache=True)
def intended_pedals(s, buf, noise, used, block, car, c) -> tuple[float, float]:
    """Intended ``(accelerator, brake)`` fractions, with motor noise on the accelerator.

    The personal IDM's acceleration, held between action points (:func:`act_on`),
    through the internal model of the car
    (:func:`hsc_cosim.models.powertrain.pedals_for_accel`). When the leader looms (with
    ``looming_braking``), the driver answers with the brake pedal rather than the engine:
    the foot goes to the brake and presses it for at least the deceleration that matches
    the leader's speed before the minimum gap, ``dv^2 / 2 (s - s0)``, or the IDM's if
    larger, as if the engine did not brake. On a haptic pedal with ``haptic_foot_stays``
    the foot stays on the accelerator, the pedal that informs it, until the leader looms:
    a slowing beyond the engine's is then done by releasing the accelerator alone. With
    ``brake_for_leader_only`` the brake does only what the leader demands (the IDM
    without its free-road term); a slowing to the driver's own desired speed beyond that
    is left to the engine.
    """
    gap, v, vl = perceived(s, buf, noise, c)
    a = intended_accel(s, buf, noise, c)
    looms = c.looming_braking and a < 0.0 and looming(gap, v, vl, s.alarm_ttc_s)
    a = act_on(s, a, looms or s.intervening)
    acc, brake = pedals_for_accel(car, v, a)
    if c.brake_for_leader_only and brake > 0.0 and not s.intervening:
        brake = pedals_for_accel(car, v, max(a, leader_accel(s, gap, v, vl, c)))[1]
    if looms:
        needed = (v - vl) ** 2 / (2.0 * max(gap - s.min_gap_m, 0.5))
        acc = 0.0
        brake = min(max(brake, max(needed, -a) / car.max_brake_decel_mps2), 1.0)
    elif s.haptic and c.haptic_foot_stays and not s.intervening:
        brake = 0.0
    pedal_noise = s.pedal_noise_frac * noise_step(noise, used, block, PEDAL_NOISE, c)
    if acc > 0.0:
        acc = min(max(acc + pedal_noise, 0.0), 1.0)
    return acc, brake


@njit(cache=True)
def feel_stiffness(s, relative_increase: float, c) -> None:
    """Feel the accelerator push back and learn from it.

    The stiffening (eq. 4's ``K_hc / K - 1``) is felt through a first-order lag of the
    personal ``haptic_reaction_s`` (haptic force cues are answered within about 0.2-0.4 s,
    faster than visual ones: Abbink, Mulder & Boer 2011). Beyond the just-noticeable
    fraction ``stiffness_jnd`` it is noticed. With ``cue_learning`` the noticed excess
    tells the driver the car should slow down: the desired speed decays at
    ``cue_learning_rate_per_s`` times the excess, down to ``min_desired_speed_factor`` of
    the limit (our hypothesis). While no pushback is noticed the learned slowdown fades
    back to the driver's own desired speed at ``cue_recovery_rate_per_s`` (0: it stays):
    an adaptation that is not reinforced decays (Smith, Ghazizadeh & Shadmehr 2006), and
    with the pedal quiet the driver drives as they would without it.
    """
    s.haptic_cue += (relative_increase - s.haptic_cue) * min(c.dt_s / s.haptic_reaction_s, 1.0)
    excess = s.haptic_cue - c.stiffness_jnd
    if c.cue_learning and excess > 0.0:
        v0 = s.desired_speed_mps * math.exp(-s.cue_learning_rate_per_s * excess * c.dt_s)
        s.desired_speed_mps = max(v0, s.min_desired_speed_mps)
    elif c.cue_learning and c.cue_recovery_rate_per_s > 0.0:
        fade = 1.0 - math.exp(-c.cue_recovery_rate_per_s * c.dt_s)
        s.desired_speed_mps += (s.own_desired_speed_mps - s.desired_speed_mps) * fade


@njit(cache=True)
def hazard(s, buf) -> bool:
    """Supervisor's danger check on the latest perception (no delay: detection).

    Danger is perceived when the car closes in on its leader with a time to
    collision below ``alarm_ttc_s`` and does not slow down.
    """
    i = s.k % s.nbuf
    closing = buf[1, i] - buf[2, i]
    if closing <= 0.0 or s.accel_felt_mps2 < 0.0:
        return False
    return buf[0, i] / closing < s.alarm_ttc_s


@njit(cache=True)
def foot_damping(pedal_k: float, pedal_b: float, foot_k: float, c) -> float:
    """Foot damping that gives pedal plus foot the driver's damping ratio."""
    return max(
        2.0 * c.foot_damping_ratio * math.sqrt((pedal_k + foot_k) * c.inertia) - pedal_b, 0.0
    )


@njit(cache=True)
def actuate(s, acc_int: float, brk_int: float, accelerator_target: float, c) -> None:
    """Move the foot towards the intended pedal fractions for one sub-step.

    The foot is an admittance around the intended angle ``S_int``:
    ``F_foot = K S_int + k_f (S_int - S) - b_f v`` (the feedforward ``K S_int`` is the
    force the driver has learned the passive pedal needs). The accelerator is the
    spring-damper of eq. 5; on a haptic pedal its stiffness is eq. 4 around the
    controller's target (or a plugin law's stiffness and added force, ``haptic.kind``),
    so the pedal settles where foot and pedal forces balance. One
    foot serves both pedals and needs ``pedal_switch_s`` to move between them. Sets the
    slot's pedal angles, ``accelerator``, ``brake``, forces and stiffness.
    """
    travel, dt = c.travel, c.dt_s
    wanted_brake = brk_int > 0.0
    if wanted_brake != s.on_brake and s.switch_left_s <= 0.0:
        s.switch_left_s = c.pedal_switch_s
        s.on_brake = wanted_brake
    on_pedal = s.switch_left_s <= 0.0
    s.switch_left_s -= dt
    s_acc = acc_int * travel if on_pedal and not s.on_brake else 0.0
    s_brk = brk_int * travel if on_pedal and s.on_brake else 0.0
    k = c.k_acc
    k_hc, push = k, 0.0
    if s.haptic and c.haptic_law == PLUGIN_LAW:  # what a user's law left in the slot
        k_hc, push = s.haptic_stiffness_n_per_rad, s.haptic_force_n
    elif s.haptic:
        k_hc = haptic_stiffness(
            s.acc_angle_rad, accelerator_target * travel, k, c.kh_release, c.kh_press, c.k_min
        )
    kf = s.foot_stiffness_n_per_rad if s_acc > 0.0 else 0.0
    bf = s.foot_b_acc if s_acc > 0.0 else 0.0
    s.acc_angle_rad, s.acc_rate_radps = pedal_step(
        s.acc_angle_rad,
        s.acc_rate_radps,
        k_hc,
        c.b_acc,
        c.inertia,
        (k + kf) * s_acc,
        kf,
        bf,
        travel,
        dt,
        push,
    )
    kf = s.foot_stiffness_n_per_rad if s_brk > 0.0 else 0.0
    bf = s.foot_b_brk if s_brk > 0.0 else 0.0
    s.brk_angle_rad, s.brk_rate_radps = pedal_step(
        s.brk_angle_rad,
        s.brk_rate_radps,
        c.k_brk,
        c.b_brk,
        c.inertia,
        (c.k_brk + kf) * s_brk,
        kf,
        bf,
        travel,
        dt,
    )
    s.accelerator_stiffness_n_per_rad = k_hc
    s.accelerator_force_n = k_hc * s.acc_angle_rad
    s.accelerator_feedback_force_n = push
    if push != 0.0:
        s.accelerator_force_n += push
    s.brake_pedal_force_n = c.k_brk * s.brk_angle_rad
    s.accelerator = s.acc_angle_rad / travel
    s.brake = s.brk_angle_rad / travel
    s.driver_brake = s.brake
