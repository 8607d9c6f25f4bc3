"""Synthetic drivers on (haptic) pedals, vectorised over the slots of equipped cars.

The same driver, foot and pedal as :mod:`hsc_cosim.driver` and
:class:`hsc_cosim.pedal_sources.DriverPedals` (manual or haptic), over numpy arrays: one
row per equipped car, each with its own participant's parameters. Each slot has its own
random generator, used only when the slot is switched on and when its blocks of 4096
normal draws run out, in the same order as the single driver, so a slot reproduces the
single driver exactly (``tests/test_fleet.py``).
"""

from __future__ import annotations

import math

import numpy as np

from hsc_cosim.config import DriverConfig, PedalConfig, VehicleConfig
from hsc_cosim.driver import PARAMETERS, DriverParams
from hsc_cosim.powertrain import G_MPS2

BLOCK = 4096
N_NOISE = 4  # gap error, closing-speed error, attention, pedal noise (the driver's order)


class FleetDrivers:
    """Drivers for ``n_slots`` equipped cars; :meth:`update` is one co-simulation sub-step."""

    def __init__(
        self,
        n_slots: int,
        driver: DriverConfig,
        pedals: PedalConfig,
        vehicle: VehicleConfig,
        speed_limit_mps: float,
        dt_s: float,
        haptic: bool,
        max_delay_s: float = 1.6 * math.exp(3 * 0.4),
    ) -> None:
        self.n, self.cfg, self.ped, self.veh = n_slots, driver, pedals, vehicle
        self.limit, self.dt, self.haptic = speed_limit_mps, dt_s, haptic
        self.p = {name: np.ones(n_slots) for name in PARAMETERS}  # harmless in empty slots
        corr = (driver.noise_correlation_s, driver.noise_correlation_s,
                driver.attention_correlation_s, driver.pedal_noise_correlation_s)  # fmt: skip
        self.phi = np.array([math.exp(-dt_s / c) for c in corr])
        self.q = np.sqrt(1.0 - self.phi**2)
        self.blocks = np.zeros((n_slots, N_NOISE, BLOCK))
        self.noise_i = np.zeros(n_slots, dtype=int)
        self.noise = np.zeros((n_slots, N_NOISE))
        self.rngs: list[np.random.Generator | None] = [None] * n_slots
        self.width = math.ceil(max_delay_s / dt_s) + 2
        self.nbuf = np.ones(n_slots, dtype=int)
        self.buf = np.zeros((3, n_slots, self.width))  # gap, own speed, leader speed
        self.k = np.full(n_slots, -1)
        self.desired = np.zeros(n_slots)
        self.min_desired = np.zeros(n_slots)
        self.foot_on_brake = np.zeros(n_slots, dtype=bool)
        self.switch_left = np.zeros(n_slots)
        self.state = np.zeros((4, n_slots))  # accelerator angle, rate; brake angle, rate
        self.stiffness = np.full(n_slots, pedals.accelerator_stiffness_n_per_rad)
        m = pedals.inertia_n_s2_per_rad
        self._m = m
        self._rows = np.arange(n_slots)

    def activate(self, slot: int, params: DriverParams, rng: np.random.Generator) -> None:
        """Seat participant ``params`` in ``slot``; ``rng`` is the session's generator."""
        for name in PARAMETERS:
            self.p[name][slot] = getattr(params, name)
        for j in range(N_NOISE):  # the single driver's order: block, then initial state
            self.blocks[slot, j] = rng.standard_normal(BLOCK)
            self.noise[slot, j] = rng.standard_normal()
        self.rngs[slot] = rng
        self.noise_i[slot] = 0
        longest = params.reaction_time_s * math.exp(3.0 * params.attention_drift)
        self.nbuf[slot] = math.ceil(longest / self.dt) + 2
        if self.nbuf[slot] > self.width:
            raise ValueError("a participant's delay exceeds the fleet's delay line")
        self.buf[:, slot] = 0.0
        self.k[slot] = -1
        self.desired[slot] = params.desired_speed_factor * self.limit
        self.min_desired[slot] = min(
            self.cfg.min_desired_speed_factor * self.limit, self.desired[slot]
        )
        self.foot_on_brake[slot] = False
        self.switch_left[slot] = 0.0
        self.state[:, slot] = 0.0
        self.stiffness[slot] = self.ped.accelerator_stiffness_n_per_rad

    def _refill(self, active: np.ndarray) -> None:
        """New blocks for the slots that used all 4096 draws (the driver's draw order)."""
        for slot in np.flatnonzero(active & (self.noise_i == BLOCK)):
            for j in range(N_NOISE):
                self.blocks[slot, j] = self.rngs[slot].standard_normal(BLOCK)
            self.noise_i[slot] = 0

    def _step_noise(self, j: int, active: np.ndarray) -> np.ndarray:
        """Advance unit-variance Ornstein-Uhlenbeck process ``j`` of the active slots."""
        x = self.phi[j] * self.noise[:, j] + self.q[j] * self.blocks[
            self._rows, j, np.minimum(self.noise_i, BLOCK - 1)
        ]
        self.noise[:, j] = np.where(active, x, self.noise[:, j])
        return self.noise[:, j]

    def update(
        self,
        active: np.ndarray,
        accelerator_target: np.ndarray,
        gap_m: np.ndarray,
        speed_mps: np.ndarray,
        leader_speed_mps: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Perceive, decide and move the feet for one sub-step; ``(accelerator, brake)``."""
        p, cfg, dt = self.p, self.cfg, self.dt
        self._refill(active)
        # perception into the delay line
        e_gap = self._step_noise(0, active)
        e_dv = self._step_noise(1, active)
        self.k = np.where(active, self.k + 1, self.k)
        i = self.k % self.nbuf
        rows = self._rows[active]
        self.buf[0, rows, i[active]] = (gap_m * np.exp(p["gap_error_rel"] * e_gap))[active]
        self.buf[1, rows, i[active]] = speed_mps[active]
        dv_err = gap_m * cfg.speed_error_inv_ttc * e_dv
        self.buf[2, rows, i[active]] = (leader_speed_mps + dv_err)[active]
        attention = self._step_noise(2, active)
        # delayed, anticipated perception
        delay = p["reaction_time_s"] * np.exp(p["attention_drift"] * attention)
        lag = np.minimum(np.minimum(np.round(delay / dt).astype(int), self.k), self.nbuf - 1)
        j = (self.k - lag) % self.nbuf
        g, v, vl = (self.buf[c, self._rows, j] for c in range(3))
        g = g + p["anticipation"] * delay * (vl - v)
        vl = np.maximum(vl, 0.0)
        # decision: personal IDM, internal model of the car, motor noise
        a = self._idm(g, v, vl)
        acc_int, brk_int = self._pedals_for_accel(v, a)
        noise = p["pedal_noise_frac"] * self._step_noise(3, active)
        acc_int = np.where(acc_int > 0.0, np.clip(acc_int + noise, 0.0, 1.0), acc_int)
        self.noise_i = np.where(active, self.noise_i + 1, self.noise_i)
        if self.haptic:  # learning from the stiffening felt in the last sub-step
            rel = self.stiffness / self.ped.accelerator_stiffness_n_per_rad - 1.0
            excess = rel - cfg.stiffness_jnd
            learnt = np.maximum(
                self.desired * np.exp(-p["cue_learning_rate_per_s"] * excess * dt),
                self.min_desired,
            )
            self.desired = np.where(active & (excess > 0.0), learnt, self.desired)
        return self._feet(active, acc_int, brk_int, accelerator_target)

    def _idm(self, gap: np.ndarray, v: np.ndarray, vl: np.ndarray) -> np.ndarray:
        p = self.p
        v = np.maximum(v, 0.0)
        a, b = p["max_accel_mps2"], p["comfort_decel_mps2"]
        dyn = v * p["time_headway_s"] + v * (v - vl) / (2.0 * np.sqrt(a * b))
        s_star = p["min_gap_m"] + np.maximum(0.0, dyn)
        desired = np.where(self.desired > 0, self.desired, 1.0)
        free = (v / desired) ** self.cfg.idm_delta
        return a * (1.0 - free - (s_star / np.maximum(gap, 0.1)) ** 2)

    def _pedals_for_accel(self, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        veh = self.veh
        resistance = np.where(
            v > 0.0,
            veh.rolling_resistance * veh.mass_kg * G_MPS2
            + 0.5 * veh.air_density_kgpm3 * veh.drag_area_m2 * v * v,
            0.0,
        )
        needed = veh.mass_kg * a + resistance
        eb = veh.engine_brake_force_n * np.minimum(1.0, v / veh.engine_brake_ref_speed_mps)
        traction = veh.tyre_mu * veh.mass_kg * G_MPS2 * veh.driven_axle_load_share
        f_max = np.minimum(
            np.minimum(veh.max_drive_force_n, veh.max_power_w / np.maximum(v, 0.1)), traction
        )
        drive = needed >= -eb
        acc = np.where(drive, np.minimum((needed + eb) / (f_max + eb), 1.0), 0.0)
        brk = np.where(
            drive, 0.0, np.minimum((-needed - eb) / (veh.mass_kg * veh.max_brake_decel_mps2), 1.0)
        )
        return acc, brk

    def _feet(
        self, active: np.ndarray, acc_int: np.ndarray, brk_int: np.ndarray, target: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        ped, dt, m = self.ped, self.dt, self._m
        travel = ped.travel_rad
        wanted_brake = brk_int > 0.0
        move = active & (wanted_brake != self.foot_on_brake) & (self.switch_left <= 0.0)
        self.switch_left = np.where(move, self.cfg.pedal_switch_s, self.switch_left)
        self.foot_on_brake = np.where(move, wanted_brake, self.foot_on_brake)
        on = self.switch_left <= 0.0
        self.switch_left = np.where(active, self.switch_left - dt, self.switch_left)
        s_acc = np.where(on & ~self.foot_on_brake, acc_int * travel, 0.0)
        s_brk = np.where(on & self.foot_on_brake, brk_int * travel, 0.0)
        k = ped.accelerator_stiffness_n_per_rad
        if self.haptic:
            err = self.state[0] - target * travel
            kh = np.where(err > 0.0, ped.kh_release_n_per_rad2, ped.kh_press_n_per_rad2)
            k_hc = np.maximum(k + kh * err, ped.min_stiffness_n_per_rad)
        else:
            k_hc = np.full(self.n, k)
        kf_all = self.p["foot_stiffness_n_per_rad"]
        zeta = self.cfg.foot_damping_ratio
        for idx, (s_int, k_pedal, k_learned, b_pedal) in enumerate((
            (s_acc, k_hc, k, ped.accelerator_damping_n_s_per_rad),
            (s_brk, np.full(self.n, ped.brake_stiffness_n_per_rad),
             ped.brake_stiffness_n_per_rad, ped.brake_damping_n_s_per_rad),
        )):  # fmt: skip
            foot_b = np.maximum(2.0 * zeta * np.sqrt((k_learned + kf_all) * m) - b_pedal, 0.0)
            pressing = s_int > 0.0
            kf = np.where(pressing, kf_all, 0.0)
            bf = np.where(pressing, foot_b, 0.0)
            angle, rate = self.state[2 * idx], self.state[2 * idx + 1]
            k_tot, b_tot = k_pedal + kf, b_pedal + bf
            force = (k_learned + kf) * s_int
            new_rate = (rate + dt / m * (force - k_tot * angle)) / (
                1.0 + dt * b_tot / m + dt * dt * k_tot / m
            )
            new_angle = angle + dt * new_rate
            low, high = new_angle <= 0.0, new_angle >= travel
            new_rate = np.where(low | high, 0.0, new_rate)
            new_angle = np.clip(new_angle, 0.0, travel)
            self.state[2 * idx] = np.where(active, new_angle, angle)
            self.state[2 * idx + 1] = np.where(active, new_rate, rate)
        self.stiffness = np.where(active, k_hc, self.stiffness)
        return self.state[0] / travel, self.state[2] / travel
