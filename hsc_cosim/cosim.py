"""The ego's signal chain for one SUMO step: sensor -> controller -> pedals -> powertrain.

Within a SUMO step the chain runs ``substeps`` sub-steps. The gap sensor's reading is
propagated through the step with the ego's own integrated motion and the leader's
speed held (the leader's trajectory is only known at SUMO steps).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hsc_cosim.config import Scenario
from hsc_cosim.follower_stopper import follower_stopper_speed
from hsc_cosim.pedal_controller import PedalController
from hsc_cosim.pedal_sources import PedalSource
from hsc_cosim.powertrain import PowertrainState, powertrain_step

FAILED_SENSOR_GAP_M = 1000.0  # paper section III: the silent failure's gap reading


class EgoChain:
    """Stateful ego chain; its public attributes are the signals of the last step.

    Without ``uses_controller`` (manual) the FollowerStopper and pedal controller are
    not run: ``v_cmd_mps`` and ``sensed_gap_m`` are NaN and the targets 0. With
    ``on_substep``, the signals are updated after every sub-step and
    ``on_substep(chain, t_s, gap_m)`` is called (a live pedal's command goes out there).
    """

    def __init__(
        self,
        scn: Scenario,
        pedal_source: PedalSource,
        uses_controller: bool = True,
        on_substep: Callable[[EgoChain, float, float], None] | None = None,
    ) -> None:
        self.vehicle = scn.vehicle
        self.ctrl = scn.controller
        self.dt_s = scn.step_length_s / scn.substeps
        self.substeps = scn.substeps
        self.pedal_controller = PedalController.from_config(scn.controller)
        self.pedals = pedal_source
        self.uses_controller = uses_controller
        self.on_substep = on_substep
        self.failed = False
        self.state = PowertrainState()
        self.sensed_gap_m = math.nan
        self.v_cmd_mps = 0.0
        self.accelerator_target = 0.0
        self.brake_target = 0.0
        self.accelerator = 0.0
        self.brake = 0.0

    @property
    def speed_mps(self) -> float:
        return self.state.speed_mps

    def step(self, t_s: float, gap_m: float, leader_speed_mps: float, failed: bool) -> float:
        """Advance one SUMO step from the true ``gap_m``; return the ego speed to apply."""
        dt = self.dt_s
        ctrl = self.ctrl
        u, dx0, d = ctrl.u_mps, ctrl.dx0_m, ctrl.d_mps2
        gap = gap_m
        seen = v_cmd = math.nan
        acc_t = brk_t = 0.0
        self.failed = failed
        for i in range(self.substeps):
            v = self.state.speed_mps
            if self.uses_controller:
                seen = FAILED_SENSOR_GAP_M if failed else gap
                v_cmd = follower_stopper_speed(seen, v, leader_speed_mps, u, dx0, d)
                acc_t, brk_t = self.pedal_controller.update(v_cmd, v, dt)
            acc, brk = self.pedals.update(t_s + i * dt, dt, acc_t, brk_t, gap, v, leader_speed_mps)
            self.state = powertrain_step(self.vehicle, self.state, acc, brk, dt)
            gap += (leader_speed_mps - self.state.speed_mps) * dt
            if self.on_substep is not None:
                self.sensed_gap_m, self.v_cmd_mps = seen, v_cmd
                self.accelerator_target, self.brake_target = acc_t, brk_t
                self.accelerator, self.brake = acc, brk
                self.on_substep(self, t_s + (i + 1) * dt, gap)
        self.sensed_gap_m = seen
        self.v_cmd_mps = v_cmd
        self.accelerator_target, self.brake_target = acc_t, brk_t
        self.accelerator, self.brake = acc, brk
        return self.state.speed_mps
