"""Scenario schema: YAML is loaded once into frozen, strictly validated models.

Every parameter of a session lives here, with its SI unit in its name. Loading fails with
:class:`ScenarioError`, whose message is one line naming the key path and the problem.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Condition = Literal["idm", "automated"]
CONDITIONS: tuple[str, ...] = get_args(Condition)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is a single line."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class NetworkConfig(_Model):
    """The ring road (paper section III: radius 42 m, single lane)."""

    radius_m: float = Field(42.0, gt=0)
    lanes: int = Field(1, ge=1, le=4)
    lane_width_m: float = Field(3.2, gt=0)
    speed_limit_mps: float = Field(7.0, gt=0)
    arc_points: int = Field(64, ge=8, description="shape points per half circle")


class TrafficConfig(_Model):
    """The SUMO-driven traffic cars (IDM family) and their initial placement."""

    n_vehicles: int = Field(20, ge=1)
    car_follow_model: Literal["IDM", "EIDM"] = "IDM"
    accel_mps2: float = Field(0.815, gt=0)
    decel_mps2: float = Field(1.5, gt=0)
    emergency_decel_mps2: float = Field(9.0, gt=0)
    tau_s: float = Field(1.0, gt=0)
    min_gap_m: float = Field(2.0, ge=0)
    length_m: float = Field(5.0, gt=0)
    delta: float = Field(4.0, gt=0, description="IDM acceleration exponent")
    sigma: float = Field(0.0, ge=0, le=1, description="SUMO driver imperfection")
    speed_factor_dev: float = Field(0.05, ge=0, lt=0.5, description="std of speedFactor")
    accel_dev_mps2: float = Field(0.01, ge=0, description="per-car std of accel")
    placement: Literal["bunched", "uniform"] = "bunched"
    bunched_spacing_m: float = Field(7.5, gt=0, description="front-to-front spacing in the bunch")
    uniform_perturbation_m: float = Field(1.0, ge=0, description="std of uniform-spacing jitter")
    eidm_params: dict[str, float] = Field(
        default_factory=dict,
        description="extra EIDM vType attributes (e.g. treaction, stepping), passed to SUMO",
    )


class PidConfig(_Model):
    """Gains of one PID of the pedal controller (paper section II-A)."""

    kp: float
    ki: float
    kd: float


class ControllerConfig(_Model):
    """FollowerStopper (paper eq. 1-2) and pedal controller (paper eq. 3)."""

    u_mps: float = Field(7.0, gt=0, description="U, the FollowerStopper's maximum speed")
    dx0_m: tuple[float, float, float] = (4.5, 5.25, 6.0)
    d_mps2: tuple[float, float, float] = (1.5, 1.0, 0.5)
    coast_band_mps: float = Field(0.25, ge=0)
    accel_pid: PidConfig = PidConfig(kp=1.0, ki=0.01, kd=0.05)
    brake_pid: PidConfig = PidConfig(kp=0.7, ki=-0.04, kd=0.1)
    pedal_servo_tau_s: float = Field(0.05, ge=0, description="active-pedal position lag")

    @model_validator(mode="after")
    def _ordered(self) -> ControllerConfig:
        if not (self.dx0_m[0] < self.dx0_m[1] < self.dx0_m[2]):
            raise ValueError("dx0_m must be strictly increasing")
        if min(self.d_mps2) <= 0:
            raise ValueError("d_mps2 must be positive")
        return self


class VehicleConfig(_Model):
    """The ego car: body, powertrain and brakes (passenger-car defaults)."""

    length_m: float = Field(5.0, gt=0)
    min_gap_m: float = Field(2.0, ge=0, description="SUMO minGap of the ego vType")
    max_speed_mps: float = Field(40.0, gt=0, description="SUMO maxSpeed of the ego vType")
    mass_kg: float = Field(1500.0, gt=0)
    max_power_w: float = Field(80_000.0, gt=0)
    max_drive_force_n: float = Field(4500.0, gt=0, description="wheel force in the lowest gear")
    tyre_mu: float = Field(0.9, gt=0)
    driven_axle_load_share: float = Field(0.6, gt=0, le=1)
    max_brake_decel_mps2: float = Field(9.0, gt=0)
    engine_brake_force_n: float = Field(900.0, ge=0, description="at or above the ref speed")
    engine_brake_ref_speed_mps: float = Field(2.0, gt=0)
    rolling_resistance: float = Field(0.012, ge=0)
    drag_area_m2: float = Field(0.7, ge=0, description="Cd * frontal area")
    air_density_kgpm3: float = Field(1.2, ge=0)
    drive_lag_s: float = Field(0.15, ge=0)
    brake_lag_s: float = Field(0.10, ge=0)


class MetricsConfig(_Model):
    """Definitions of the paper's metrics (section IV)."""

    transient_s: float = Field(75.0, ge=0)
    standstill_speed_mps: float = Field(0.1, gt=0, description="below this a car stands")
    sustained_window_s: float = Field(30.0, gt=0)
    brake_threshold_frac: float = Field(0.05, gt=0, lt=1)
    idm_brake_decel_mps2: float = Field(
        0.5, gt=0, description="idm ego: a braking instance is a deceleration beyond this"
    )


class Scenario(_Model):
    """A complete, validated session description."""

    name: str = "ring"
    seed: int = Field(1, ge=0)
    duration_s: float = Field(480.0, gt=0)
    step_length_s: float = Field(0.1, gt=0, le=1)
    substep_s: float = Field(0.02, gt=0, description="co-simulation sub-step (pedals, car)")
    condition: Condition = "automated"
    collision_action: Literal["stop", "continue"] = "stop"
    network: NetworkConfig = NetworkConfig()
    traffic: TrafficConfig = TrafficConfig()
    controller: ControllerConfig = ControllerConfig()
    vehicle: VehicleConfig = VehicleConfig()
    metrics: MetricsConfig = MetricsConfig()

    @property
    def ring_length_m(self) -> float:
        """Nominal ring circumference 2 pi R (the built loop is checked against it)."""
        return 2.0 * math.pi * self.network.radius_m

    @property
    def n_steps(self) -> int:
        return round(self.duration_s / self.step_length_s)

    @property
    def substeps(self) -> int:
        """Co-simulation sub-steps per SUMO step."""
        return round(self.step_length_s / self.substep_s)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        n_steps = self.duration_s / self.step_length_s
        if abs(n_steps - round(n_steps)) > 1e-6:
            raise ValueError("duration_s must be a whole number of step_length_s")
        ratio = self.step_length_s / self.substep_s
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("substep_s must divide step_length_s")
        t = self.traffic
        occupied_m = t.n_vehicles * (t.length_m + t.min_gap_m) + self.vehicle.length_m
        if occupied_m > self.ring_length_m:
            raise ValueError(
                f"traffic.n_vehicles: {t.n_vehicles + 1} cars need {occupied_m:.1f} m "
                f"but the ring is {self.ring_length_m:.1f} m"
            )
        if t.placement == "bunched" and t.bunched_spacing_m < t.length_m:
            raise ValueError("traffic.bunched_spacing_m: shorter than a car")
        if t.placement == "bunched" and t.n_vehicles * t.bunched_spacing_m > self.ring_length_m:
            raise ValueError("traffic.bunched_spacing_m: the bunch is longer than the ring")
        return self


def _one_line(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "scenario"
    msg = first["msg"].removeprefix("Value error, ")
    extra = f" (+{err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{loc}: {msg}{extra}"


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    """Validate a mapping into a :class:`Scenario`, raising a one-line :class:`ScenarioError`."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: the top level must be a mapping of keys")
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: {_one_line(err)}") from None


def load_scenario(path: str | Path, **overrides: object) -> Scenario:
    """Read a YAML scenario file; ``overrides`` replace top-level keys (e.g. ``seed``)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read ({err})") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ScenarioError(f"{path}: not valid YAML{where}") from None
    data = {} if data is None else data
    if isinstance(data, dict):
        data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    return scenario_from_dict(data, str(path))
