"""The automated ego chain vectorised over arrays of equipped cars (many cars per step).

Same models as the single-car chain (:mod:`hsc_cosim.cosim`): FollowerStopper (paper
eq. 1-2), the accelerate / coast / brake selection with its two PIDs (eq. 3), the active
pedals' servo lag and the powertrain, each written once more over numpy arrays, one row
per equipped car (a *slot*). No per-vehicle Python object is touched in the hot loop.
Slots are switched on when an equipped car enters the network and off when it leaves;
a fresh slot starts from the car's insertion speed with every memory cleared.
``tests/test_fleet.py`` checks that a fleet equals the single-car chain car by car.
"""

from __future__ import annotations

import numpy as np

from hsc_cosim.config import Scenario
from hsc_cosim.cosim import FAILED_SENSOR_GAP_M
from hsc_cosim.powertrain import G_MPS2, lag_gain

ACCELERATE, COAST, BRAKE = 1, 0, -1


def follower_stopper_speeds(
    gap_m: np.ndarray,
    speed_mps: np.ndarray,
    leader_speed_mps: np.ndarray,
    u_mps: float | np.ndarray,
    dx0_m: tuple[float, float, float],
    d_mps2: tuple[float, float, float],
) -> np.ndarray:
    """``v_cmd`` of paper eq. 1-2 for arrays of cars (as :func:`follower_stopper_speed`)."""
    dv_neg = np.minimum(leader_speed_mps - speed_mps, 0.0)
    half_dv2 = 0.5 * dv_neg * dv_neg
    dx1 = dx0_m[0] + half_dv2 / d_mps2[0]
    dx2 = dx0_m[1] + half_dv2 / d_mps2[1]
    dx3 = dx0_m[2] + half_dv2 / d_mps2[2]
    r = np.clip(leader_speed_mps, 0.0, u_mps)
    ramp2 = r * (gap_m - dx1) / (dx2 - dx1)
    ramp3 = r + (u_mps - r) * (gap_m - dx2) / (dx3 - dx2)
    return np.where(
        gap_m <= dx1, 0.0, np.where(gap_m <= dx2, ramp2, np.where(gap_m <= dx3, ramp3, u_mps))
    )


class _Pids:
    """One PID per slot (clamped to [0, 1], conditional-integration anti-windup)."""

    def __init__(self, n: int, kp: float, ki: float, kd: float) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.integral = np.zeros(n)
        self.prev = np.zeros(n)
        self.has_prev = np.zeros(n, dtype=bool)

    def reset(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0
        self.has_prev[mask] = False

    def update(self, error: np.ndarray, dt_s: float, mask: np.ndarray) -> np.ndarray:
        """Outputs for every slot; the state changes only where ``mask``."""
        deriv = np.where(self.has_prev, (error - self.prev) / dt_s, 0.0)
        candidate = self.integral + error * dt_s
        raw = self.kp * error + self.ki * candidate + self.kd * deriv
        out = np.clip(raw, 0.0, 1.0)
        ki_e = self.ki * error
        pushes_out = ((raw > 1.0) & (ki_e > 0.0)) | ((raw < 0.0) & (ki_e < 0.0))
        self.integral = np.where(mask & ~pushes_out, candidate, self.integral)
        self.prev = np.where(mask, error, self.prev)
        self.has_prev |= mask
        return out


class FleetChain:
    """The chain for ``n_slots`` equipped cars; arrays indexed by slot.

    Without ``drivers`` the active pedals servo to the controller's targets (automated);
    with :class:`hsc_cosim.fleet_driver.FleetDrivers` each car's driver works its pedals,
    haptic or not (then ``uses_controller`` False skips the controller: manual).
    """

    def __init__(
        self, scn: Scenario, n_slots: int, drivers=None, uses_controller: bool = True
    ) -> None:
        self.n = n_slots
        self.drivers = drivers
        self.uses_controller = uses_controller
        c, veh = scn.controller, scn.vehicle
        self.u, self.dx0, self.d, self.band = c.u_mps, c.dx0_m, c.d_mps2, c.coast_band_mps
        self.substeps = scn.substeps
        self.dt_s = scn.step_length_s / scn.substeps
        self.servo_gain = lag_gain(self.dt_s, c.pedal_servo_tau_s)
        self.acc_pid = _Pids(n_slots, c.accel_pid.kp, c.accel_pid.ki, c.accel_pid.kd)
        self.brk_pid = _Pids(n_slots, c.brake_pid.kp, c.brake_pid.ki, c.brake_pid.kd)
        self.veh = veh
        self.traction_n = veh.tyre_mu * veh.mass_kg * G_MPS2 * veh.driven_axle_load_share
        self.rolling_n = veh.rolling_resistance * veh.mass_kg * G_MPS2
        self.drag = 0.5 * veh.air_density_kgpm3 * veh.drag_area_m2
        self.drive_gain = lag_gain(self.dt_s, veh.drive_lag_s)
        self.brake_gain = lag_gain(self.dt_s, veh.brake_lag_s)
        self.active = np.zeros(n_slots, dtype=bool)
        self.mode = np.full(n_slots, COAST)
        self.speed_mps = np.zeros(n_slots)
        self.drive_force_n = np.zeros(n_slots)
        self.brake_force_n = np.zeros(n_slots)
        self.accel_mps2 = np.zeros(n_slots)
        self.accelerator = np.zeros(n_slots)
        self.brake = np.zeros(n_slots)
        self.v_cmd_mps = np.zeros(n_slots)

    def activate(self, slots: np.ndarray, speed_mps: np.ndarray) -> None:
        """Start ``slots`` afresh at the cars' current speeds."""
        mask = np.zeros(self.n, dtype=bool)
        mask[slots] = True
        self.active |= mask
        self.acc_pid.reset(mask)
        self.brk_pid.reset(mask)
        self.mode[mask] = COAST
        for arr in (self.drive_force_n, self.brake_force_n, self.accel_mps2, self.accelerator,
                    self.brake):  # fmt: skip
            arr[mask] = 0.0
        self.speed_mps[slots] = speed_mps

    def deactivate(self, slots: np.ndarray) -> None:
        self.active[slots] = False

    def _powertrain(self, acc: np.ndarray, brk: np.ndarray) -> None:
        veh, dt, v = self.veh, self.dt_s, self.speed_mps
        f_max = np.minimum(
            np.minimum(veh.max_drive_force_n, veh.max_power_w / np.maximum(v, 0.1)),
            self.traction_n,
        )
        fade = np.minimum(1.0, v / veh.engine_brake_ref_speed_mps)
        engine_brake = veh.engine_brake_force_n * fade
        target = acc * f_max - (1.0 - acc) * engine_brake
        self.drive_force_n = self.drive_force_n + self.drive_gain * (target - self.drive_force_n)
        brake_target = brk * veh.mass_kg * veh.max_brake_decel_mps2
        self.brake_force_n = self.brake_force_n + self.brake_gain * (
            brake_target - self.brake_force_n
        )
        resistance = np.where(v > 0.0, self.rolling_n + self.drag * v * v, 0.0)
        accel = (self.drive_force_n - self.brake_force_n - resistance) / veh.mass_kg
        v_next = v + accel * dt
        stopped = v_next < 0.0
        self.accel_mps2 = np.where(stopped, -v / dt, accel)
        self.speed_mps = np.where(stopped, 0.0, v_next)

    def _controller(
        self, gap: np.ndarray, v: np.ndarray, v_lead: np.ndarray, failed: np.ndarray, u
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Target pedal positions (paper eq. 3) and ``v_cmd`` (eq. 1-2) of every slot."""
        act, dt = self.active, self.dt_s
        seen = np.where(failed, FAILED_SENSOR_GAP_M, gap)
        v_cmd = follower_stopper_speeds(seen, v, v_lead, u, self.dx0, self.d)
        error = v_cmd - v
        mode = np.where(error > 0.0, ACCELERATE, np.where(error >= -self.band, COAST, BRAKE))
        changed = act & (mode != self.mode)
        self.acc_pid.reset(changed & (self.mode == ACCELERATE))
        self.brk_pid.reset(changed & (self.mode == BRAKE))
        self.mode = np.where(act, mode, self.mode)
        accel_on, brake_on = act & (mode == ACCELERATE), act & (mode == BRAKE)
        acc_t = np.where(accel_on, self.acc_pid.update(error, dt, accel_on), 0.0)
        brk_t = np.where(brake_on, self.brk_pid.update(-error, dt, brake_on), 0.0)
        return acc_t, brk_t, v_cmd

    def step(
        self,
        gap_m: np.ndarray,
        leader_speed_mps: np.ndarray,
        failed: np.ndarray,
        u_mps: np.ndarray | None = None,
    ) -> None:
        """Advance every active slot one SUMO step (``substeps`` sub-steps) in place.

        ``gap_m`` is each car's true gap; it is propagated within the step with the car's
        own motion and the leader's speed held, as in the single-car chain. ``u_mps``
        gives each car its own ``U`` (the speed limit where it drives); default the
        scenario's.
        """
        u = self.u if u_mps is None else u_mps
        act = self.active
        gap = gap_m.astype(float)
        dt = self.dt_s
        zero = np.zeros(self.n)
        for _ in range(self.substeps):
            v = self.speed_mps
            if self.uses_controller:
                acc_t, brk_t, v_cmd = self._controller(gap, v, leader_speed_mps, failed, u)
            else:
                acc_t = brk_t = v_cmd = zero
            if self.drivers is None:
                g = self.servo_gain
                servo_acc = self.accelerator + g * (acc_t - self.accelerator)
                self.accelerator = np.where(act, servo_acc, 0.0)
                self.brake = np.where(act, self.brake + g * (brk_t - self.brake), 0.0)
            else:
                acc, brk = self.drivers.update(act, acc_t, gap, v, leader_speed_mps)
                self.accelerator, self.brake = np.where(act, acc, 0.0), np.where(act, brk, 0.0)
            speed_before = self.speed_mps
            self._powertrain(self.accelerator, self.brake)
            self.speed_mps = np.where(act, self.speed_mps, speed_before)
            gap = gap + (leader_speed_mps - self.speed_mps) * dt
            self.v_cmd_mps = v_cmd
