"""The co-simulation chain of equipped cars: sensor -> controller -> pedals -> powertrain.

One implementation for one car or many: the chain's state is a structured array with
one record (a *slot*) per equipped car, and one compiled (numba) kernel advances every
active slot through the SUMO step's sub-steps, calling the scalar models of
:mod:`hsc_cosim.models.follower_stopper` (paper eq. 1-2), :mod:`hsc_cosim.models.pedal_controller`
and
:mod:`hsc_cosim.models.pid` (eq. 3), :mod:`hsc_cosim.models.haptic_pedal` (eq. 4-5),
:mod:`hsc_cosim.models.driver` and :mod:`hsc_cosim.models.powertrain`. No per-vehicle Python object
is touched in the hot loop; the single-car ring is a chain of one slot.

Within a SUMO step the gap sensor's reading is propagated through the sub-steps with
the car's own integrated motion and the leader's speed held (the leader's trajectory
is only known at SUMO steps).

Each slot's pedals are worked by one of four kinds:

* ``AUTOMATED``: active pedals servo to the controller's targets (feet off).
* ``DRIVER``: a synthetic participant's foot, on a haptic pedal (eq. 4) or a passive one.
* ``SUPERVISED``: automation watched by a participant who takes over after a hazard
  (their takeover time later, braking at least as the kinematics demand); from then
  on the driver's pedals override the automation (it disengages, as an ACC does).
* ``EXTERNAL``: positions given from outside every sub-step (a trace, a live pedal);
  on a haptic pedal the chain computes the stiffness of eq. 4 to send back.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from hsc_cosim.models import driver as drv
from hsc_cosim.models.controllers import (
    ADAPTIVE_FOLLOWER_STOPPER,
    HEADWAY_FOLLOWER_STOPPER,
    PI_SATURATION,
    mean_speed_update,
    pi_saturation_speed,
    safe_speed,
)
from hsc_cosim.models.follower_stopper import follower_stopper_speed
from hsc_cosim.models.haptic_pedal import haptic_stiffness
from hsc_cosim.models.kernels import entry_point, njit
from hsc_cosim.models.pedal_controller import ACCELERATE, BRAKE, pedal_mode
from hsc_cosim.models.pedal_sources import PedalInput
from hsc_cosim.models.pid import pid_update
from hsc_cosim.models.powertrain import car_of, lag_gain, powertrain_step
from hsc_cosim.scenario.controllers import CONTROLLERS

FAILED_SENSOR_GAP_M = 1000.0  # paper section III: the silent failure's gap reading
AUTOMATED, DRIVER, SUPERVISED, EXTERNAL = 0, 1, 2, 3
KINDS = {"automated": AUTOMATED, "driver": DRIVER, "supervised": SUPERVISED, "external": EXTERNAL}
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
    speed_error_inv_ttc: float
    idm_delta: float
    stiffness_jnd: float
    pedal_switch_s: float
    looming_braking: bool
    cue_learning: bool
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
        d.speed_error_inv_ttc,
        d.idm_delta,
        d.stiffness_jnd,
        d.pedal_switch_s,
        d.looming_braking,
        d.cue_learning,
        d.foot_damping_ratio,
        phi,
        tuple(math.sqrt(1.0 - x * x) for x in phi),
        (r.range_noise_m, r.range_rate_noise_mps, r.every(dt)),
    )


@njit(cache=True)
def target_speed(s, gap_m, leader_speed_mps, u_mps, c, new_step) -> float:
    """``v_cmd`` of slot ``s``'s law (``controller.kind``), under the safety layer.

    The car's mean speed is updated every sub-step; the PI with saturation's recursion
    once per SUMO step (``new_step``: its first sub-step), so its integral action does
    not depend on the sub-step; ``U`` is the road's (``u_mps``)
    except for the adaptive FollowerStopper (mean speed + ``u_margin_mps``, at most
    the road's). With ``safety_decel_mps2`` above 0 the command never exceeds
    :func:`hsc_cosim.models.controllers.safe_speed` for the sensed gap; each time the cap
    starts to bind counts one intervention (``safety_interventions``).
    """
    v = s.speed_mps
    s.mean_speed_mps = mean_speed_update(s.mean_speed_mps, v, c.dt_s, c.window_s)
    if c.law == PI_SATURATION:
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


@njit(cache=True)
def _servo(s, acc_t: float, brk_t: float, c) -> None:
    """Active pedals: first-order lag to the targets (exactly discretised)."""
    s.accelerator += c.servo_gain * (acc_t - s.accelerator)
    s.brake += c.servo_gain * (brk_t - s.brake)
    s.accelerator_force_n = s.brake_pedal_force_n = s.accelerator_stiffness_n_per_rad = math.nan


@njit(cache=True)
def _drive(s, buf, noise, used, block, gap, vl, acc_t, car, c) -> None:
    """A participant perceives, decides and moves the foot (haptic: and feels and learns)."""
    drv.observe(s, buf, noise, used, block, gap, s.speed_mps, vl, c)
    acc_int, brk_int = drv.intended_pedals(s, buf, noise, used, block, car, c)
    if s.haptic:
        drv.feel_stiffness(s, s.accelerator_stiffness_n_per_rad / c.k_acc - 1.0, c)
    drv.actuate(s, acc_int, brk_int, acc_t, c)


@njit(cache=True)
def advance(
    slots,
    delay,
    noise,
    used,
    blocks,
    gap_m,
    leader_speed_mps,
    failed,
    u_mps,
    ext,
    t_s,
    n_sub,
    reserve,
    car,
    c,
    start,
) -> bool:
    """Advance every active slot ``n_sub`` sub-steps from ``t_s``, in place.

    ``start``: the first of these sub-steps begins a SUMO step (per-step laws update).

    ``gap_m`` is propagated in place. ``ext`` holds ``(accelerator, brake)`` of
    ``EXTERNAL`` slots. Returns True when a slot has fewer than ``reserve`` unused
    draws in a noise block (the caller refills them before the next call).
    """
    dt = c.dt_s
    refill = False
    for i in range(slots.shape[0]):
        s = slots[i]
        if not s.active:
            continue
        buf, nz, us, blk = delay[i], noise[i], used[i], blocks[i]
        gap, vl = gap_m[i], leader_speed_mps[i]
        for j in range(n_sub):
            t = t_s + j * dt
            acc_t = brk_t = 0.0
            if s.controller:
                sensed, sensed_vl = radar(s, nz, us, blk, gap, vl, c)
                acc_t, brk_t = controller_targets(
                    s, sensed, sensed_vl, failed[i], u_mps[i], c, j == 0 and start
                )
            if s.kind == AUTOMATED:
                _servo(s, acc_t, brk_t, c)
            elif s.kind == EXTERNAL:
                s.accelerator, s.brake = ext[i, 0], ext[i, 1]
                s.accelerator_stiffness_n_per_rad = c.k_acc
                if s.haptic:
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
                    s.intervene_s = t + s.takeover_time_s * math.exp(
                        s.attention_drift * nz[drv.ATTENTION]
                    )
                if t >= s.intervene_s:
                    s.intervened = s.intervening = s.on_brake = True
                _servo(s, acc_t, brk_t, c)
                s.driver_brake = 0.0
            s.accelerator_target, s.brake_target = acc_t, brk_t
            s.speed_mps, s.drive_force_n, s.brake_force_n, s.accel_mps2 = powertrain_step(
                car, s.speed_mps, s.drive_force_n, s.brake_force_n, s.accelerator, s.brake, dt
            )
            gap += (vl - s.speed_mps) * dt
        gap_m[i] = gap
        for j in range(us.shape[0]):
            if us[j] > BLOCK - reserve:
                refill = True
    return refill


class Chain:
    """The chain of ``n_slots`` equipped cars; ``slots[name]`` is a signal by slot.

    Parameters
    ----------
    scn : Scenario or HighwayScenario
        Controller, vehicle, pedals, driver model, step and sub-step.
    n_slots : int
        Most equipped cars at once.

    The delay lines are sized for the longest reaction delay the population's bounds
    allow.
    """

    def __init__(self, scn, n_slots: int) -> None:
        self.c = params_of(scn)
        self.car = car_of(scn.vehicle)
        self.substeps = scn.substeps
        self.dt_s = self.c.dt_s
        self._min_desired_factor = scn.driver.min_desired_speed_factor
        pop = scn.population
        max_delay_s = pop.reaction_time_s.hi * math.exp(3.0 * pop.attention_drift.hi)
        self.width = math.ceil(max_delay_s / self.dt_s) + 2
        self.slots = np.zeros(n_slots, dtype=SLOT)
        self.delay = np.zeros((n_slots, 3, self.width))
        self._radar = scn.sensor.noisy
        n_noise = 6 if self._radar else 4  # the driver's processes, the radar's errors
        self.noise = np.zeros((n_slots, n_noise))
        self.used = np.zeros((n_slots, n_noise), dtype=np.int64)
        self.blocks = np.zeros((n_slots, n_noise, BLOCK))
        self.rngs: list[np.random.Generator | None] = [None] * n_slots
        self.ext = np.zeros((n_slots, 2))
        self._u = np.full(n_slots, scn.controller.u_mps)
        self._no_failure = np.zeros(n_slots, dtype=bool)
        self._advance = advance  # its compiled entry point after the first call

    def __getattr__(self, name: str) -> np.ndarray:
        if name in SIGNALS:
            return self.slots[name]
        raise AttributeError(name)

    def activate(
        self,
        slot: int,
        kind: str,
        speed_mps: float = 0.0,
        haptic: bool = False,
        controller: bool = True,
        params: drv.DriverParams | None = None,
        rng: np.random.Generator | None = None,
        speed_limit_mps: float = math.nan,
        mean_speed_mps: float | None = None,
    ) -> None:
        """Start ``slot`` afresh at ``speed_mps``, every memory cleared.

        ``DRIVER`` and ``SUPERVISED`` slots seat participant ``params`` (desired speed a
        factor of ``speed_limit_mps``); ``rng`` then draws their noise, and the errors
        of a noisy gap sensor (``scenario.sensor``) of any slot with a controller.
        ``mean_speed_mps`` starts the car's running mean speed (the adaptive U and the
        PI's U) where the car has a history (its chain takes over a car that drove
        before); default its speed.
        """
        self.slots[slot] = np.zeros((), dtype=SLOT)
        s = self.slots[slot]
        s["kind"] = KINDS[kind]
        s["active"], s["haptic"], s["controller"] = True, haptic, controller
        s["speed_mps"] = s["mean_speed_mps"] = s["law_cmd_mps"] = speed_mps
        if mean_speed_mps is not None:
            s["mean_speed_mps"] = mean_speed_mps
        for name in (
            "acc_prev",
            "brk_prev",
            "detected_s",
            "intervene_s",
            "v_cmd_mps",
            "sensed_gap_m",
            "accelerator_force_n",
            "brake_pedal_force_n",
            "held_accel_mps2",
        ):
            s[name] = math.nan
        s["accelerator_stiffness_n_per_rad"] = self.c.k_acc
        s["driver_brake"] = math.nan if kind == "automated" else 0.0
        s["intervene_s"] = math.inf
        if s["kind"] in (DRIVER, SUPERVISED):
            if params is None or rng is None:
                raise ValueError(f"a {kind} slot needs a participant and a generator")
            self._seat(slot, params, rng, speed_limit_mps)
        if self._radar and controller:
            if rng is None:
                raise ValueError("a noisy gap sensor needs a generator")
            for j in (drv.RANGE, drv.RANGE_RATE):  # after the driver's: theirs unchanged
                self.blocks[slot, j] = rng.standard_normal(BLOCK)
                self.used[slot, j] = 0
            self.rngs[slot] = rng

    def _seat(self, slot: int, p: drv.DriverParams, rng: np.random.Generator, limit: float) -> None:
        s, c = self.slots[slot], self.c
        for name in drv.PARAMETERS:
            s[name] = getattr(p, name)
        for j in range(4):  # each process: its block, then its initial state
            self.blocks[slot, j] = rng.standard_normal(BLOCK)
            self.noise[slot, j] = rng.standard_normal()
        self.used[slot] = 0
        self.rngs[slot] = rng
        longest = p.reaction_time_s * math.exp(3.0 * p.attention_drift)
        s["nbuf"] = math.ceil(longest / self.dt_s) + 2
        if s["nbuf"] > self.width:
            raise ValueError("a participant's delay exceeds the chain's delay line")
        self.delay[slot] = 0.0
        s["k"] = -1
        s["desired_speed_mps"] = p.desired_speed_factor * limit
        s["min_desired_speed_mps"] = min(self._min_desired_factor * limit, s["desired_speed_mps"])
        s["foot_b_acc"] = drv.foot_damping.py_func(c.k_acc, c.b_acc, p.foot_stiffness_n_per_rad, c)
        s["foot_b_brk"] = drv.foot_damping.py_func(c.k_brk, c.b_brk, p.foot_stiffness_n_per_rad, c)

    def deactivate(self, slot: int | np.ndarray) -> None:
        self.slots["active"][slot] = False

    def _refill(self, reserve: int) -> None:
        """New draws for the processes that have fewer than ``reserve`` left (per slot)."""
        low = (self.used > BLOCK - reserve) & self.slots["active"][:, None]
        for slot, j in zip(*np.nonzero(low), strict=True):
            i = self.used[slot, j]
            rest = self.blocks[slot, j, i:].copy()
            self.blocks[slot, j, : rest.size] = rest
            self.blocks[slot, j, rest.size :] = self.rngs[slot].standard_normal(i)
            self.used[slot, j] = 0

    def step(
        self,
        t_s: float,
        gap_m: np.ndarray,
        leader_speed_mps: np.ndarray,
        failed: np.ndarray | None = None,
        u_mps: np.ndarray | None = None,
    ) -> None:
        """Advance every active slot one SUMO step from the cars' true gaps.

        ``failed`` marks slots whose sensor has silently failed; ``u_mps`` gives each
        car its own ``U`` (the speed limit where it drives); default the scenario's.
        """
        gap = np.array(gap_m, dtype=float)
        self.substep(t_s, gap, leader_speed_mps, failed, u_mps, self.substeps)

    def substep(
        self, t_s, gap_m, leader_speed_mps, failed=None, u_mps=None, n_sub=1, start=True
    ) -> None:
        """Advance ``n_sub`` sub-steps; ``gap_m`` (float array) is propagated in place.

        ``start``: the first of them begins a SUMO step.
        """
        failed = self._no_failure if failed is None else failed
        u = self._u if u_mps is None else u_mps
        # the entry point takes exactly the first call's types (numba's dispatcher spends
        # ~0.3 ms a call resolving the named tuples): plain floats and ints, the same arrays
        plain = type(t_s) is float and type(n_sub) is int
        args = (
            self.slots,
            self.delay,
            self.noise,
            self.used,
            self.blocks,
            gap_m,
            leader_speed_mps,
            failed,
            u,
            self.ext,
            t_s,
            n_sub,
            self.substeps,
            self.car,
            self.c,
            start,
        )
        if (self._advance if plain else advance)(*args):
            self._refill(self.substeps)
        if self._advance is advance and plain:
            self._advance = entry_point(advance, *args)


class SingleCar:
    """One equipped car on the ring: a :class:`Chain` of one slot with scalar signals.

    With a :class:`hsc_cosim.models.pedal_sources.PedalInput` (``pedal_input``) the chain runs
    sub-step by sub-step, reading the input before each and calling
    ``on_substep(car, t_s, gap_m)`` after each (a live pedal's command goes out there).
    """

    def __init__(
        self,
        chain: Chain,
        pedal_input: PedalInput | None = None,
        on_substep: Callable[[SingleCar, float, float], None] | None = None,
    ) -> None:
        self.chain = chain
        self.s = chain.slots[0]
        self.pedal_input = pedal_input
        self.on_substep = on_substep
        self.failed = False
        self._gap = np.zeros(1)
        self._lead = np.zeros(1)
        self._failed = np.zeros(1, dtype=bool)

    def __getattr__(self, name: str) -> float:
        if name in SIGNALS:
            return float(self.s[name])
        raise AttributeError(name)

    @property
    def uses_controller(self) -> bool:
        return bool(self.s["controller"])

    def step(self, t_s: float, gap_m: float, leader_speed_mps: float, failed: bool) -> float:
        """Advance one SUMO step from the true ``gap_m``; return the speed to apply."""
        self._gap[0], self._lead[0], self._failed[0] = gap_m, leader_speed_mps, failed
        self.failed = failed
        ch, src = self.chain, self.pedal_input
        if src is None:
            ch.substep(t_s, self._gap, self._lead, self._failed, None, ch.substeps)
            return float(self.s["speed_mps"])
        s, dt = self.s, ch.dt_s
        for i in range(ch.substeps):
            t = t_s + i * dt
            ch.ext[0] = src.read(t, dt)
            s["kind"] = EXTERNAL if src.in_control else AUTOMATED
            ch.substep(t, self._gap, self._lead, self._failed, start=i == 0)
            if src.in_control:
                s["accelerator_force_n"] = src.accelerator_force_n
                s["brake_pedal_force_n"] = src.brake_force_n
            s["driver_brake"] = src.driver_brake
            if self.on_substep is not None:
                self.on_substep(self, t + dt, float(self._gap[0]))
        return float(s["speed_mps"])


def warm_up(scn) -> None:
    """Compile (or load from numba's cache) the chain's kernel now.

    A paced live session calls this before its clock starts, so the first use of the
    kernel never makes its first sub-steps late.
    """
    chain = Chain(scn, 1)
    chain.activate(0, "external", haptic=True)
    chain.substep(0.0, np.array([10.0]), np.zeros(1))
