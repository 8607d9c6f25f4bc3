"""PID with anti-windup and the accelerate / coast / brake selection (paper eq. 3)."""

import math

import numpy as np
import pytest

from hsc_cosim.models.automation import controller_targets
from hsc_cosim.models.chain import Chain
from hsc_cosim.models.pedal_controller import ACCELERATE, BRAKE, COAST, pedal_mode
from hsc_cosim.models.pid import pid_update
from hsc_cosim.scenario.schema import RingScenario


class Pid:
    """Stateful wrapper around :func:`pid_update` for the tests."""

    def __init__(self, kp, ki, kd):
        self.gains, self.integral, self.prev = (kp, ki, kd), 0.0, math.nan

    def update(self, error, dt):
        out, self.integral = pid_update(error, dt, *self.gains, self.integral, self.prev)
        self.prev = error
        return out


@pytest.mark.parametrize(
    "error, mode",
    [(0.01, ACCELERATE), (0.0, COAST), (-0.1, COAST), (-0.25, COAST), (-0.2501, BRAKE)],
)
def test_mode_around_the_dead_band(error, mode):
    assert pedal_mode(error) == mode


def controller(scn=None):
    """``update(v_cmd, v)``: the chain's controller of an automated slot at a gap giving v_cmd."""
    ch = Chain(scn or RingScenario(), 1)
    ch.activate(0, "automated")
    s = ch.slots[0]

    def update(v_cmd, v):
        s["speed_mps"] = v
        # a leader at v_cmd, far beyond the thresholds at U = v_cmd: the FollowerStopper's U
        return controller_targets(s, 100.0, v_cmd, False, v_cmd, ch.c)

    return update, s


def test_controller_outputs_one_pedal_at_a_time():
    update, _ = controller()
    assert update(5.0, 4.0) == (pytest.approx(1.0), 0.0)  # Kp 1 * 1 m/s
    assert update(4.0, 4.1) == (0.0, 0.0)  # coast: both released
    acc, brk = update(3.0, 4.0)  # brake: Kp 0.7 * 1 m/s overspeed
    assert acc == 0.0
    assert brk == pytest.approx(0.7 - 0.04 * 0.02)  # Kp e + Ki e dt


def test_inactive_pid_is_reset():
    update, s = controller()
    for _ in range(100):
        update(4.5, 4.0)
    assert s["acc_integral"] > 0.0
    update(4.0, 4.1)  # coast
    assert s["acc_integral"] == 0.0 and np.isnan(s["acc_prev"])


def test_anti_windup_holds_integral_while_saturated():
    pid = Pid(kp=1.0, ki=0.5, kd=0.0)
    for _ in range(1000):
        assert pid.update(5.0, 0.1) == 1.0
    assert pid.integral == 0.0  # saturated from the first sample: nothing accumulated
    # without anti-windup the integral would be 500 and hold the output at 1 for long
    assert pid.update(-0.1, 0.1) == 0.0
    free = Pid(kp=1.0, ki=0.5, kd=0.0)
    for _ in range(10):
        free.update(0.2, 0.1)
    assert free.integral == pytest.approx(0.2)


def test_negative_ki_as_printed_reduces_brake_over_time_and_stays_clamped():
    pid = Pid(kp=0.7, ki=-0.04, kd=0.1)
    first = pid.update(1.0, 0.1)
    later = [pid.update(1.0, 0.1) for _ in range(500)]
    assert first == pytest.approx(0.7 - 0.004 + 0.0)
    assert later[-1] < first
    assert min(later) >= 0.0


def test_derivative_acts_on_error_change():
    pid = Pid(kp=0.0, ki=0.0, kd=0.05)
    assert pid.update(0.5, 0.1) == 0.0  # no derivative on the first sample
    assert pid.update(0.7, 0.1) == pytest.approx(0.05 * 2.0)
