"""PID with anti-windup and the accelerate / coast / brake selection (paper eq. 3)."""

import pytest

from hsc_cosim.config import ControllerConfig
from hsc_cosim.pedal_controller import ACCELERATE, BRAKE, COAST, PedalController, pedal_mode
from hsc_cosim.pid import Pid


@pytest.mark.parametrize(
    "error, mode",
    [(0.01, ACCELERATE), (0.0, COAST), (-0.1, COAST), (-0.25, COAST), (-0.2501, BRAKE)],
)
def test_mode_around_the_dead_band(error, mode):
    assert pedal_mode(error) == mode


def test_controller_outputs_one_pedal_at_a_time():
    pc = PedalController.from_config(ControllerConfig())
    assert pc.update(5.0, 4.0, 0.02) == (pytest.approx(1.0), 0.0)  # Kp 1 * 1 m/s
    assert pc.update(4.0, 4.1, 0.02) == (0.0, 0.0)  # coast: both released
    acc, brk = pc.update(3.0, 4.0, 0.02)  # brake: Kp 0.7 * 1 m/s overspeed
    assert acc == 0.0
    assert brk == pytest.approx(0.7 - 0.04 * 0.02)  # Kp e + Ki e dt


def test_inactive_pid_is_reset():
    pc = PedalController.from_config(ControllerConfig())
    for _ in range(100):
        pc.update(4.5, 4.0, 0.02)
    assert pc.accel.integral > 0.0
    pc.update(4.0, 4.1, 0.02)  # coast
    assert pc.accel.integral == 0.0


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
