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

Condition = Literal["idm", "manual", "haptic", "automated"]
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
    headway_s: float = Field(
        0.0, ge=0, description="open roads: thresholds grow by headway_s * v (0: eq. 2)"
    )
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


class PedalConfig(_Model):
    """Pedal mechanics (paper eq. 4-5). ``S`` is a pedal angle in rad, ``K`` in N/rad.

    The pedal fraction used everywhere else is ``S / travel_rad``. Feedback (eq. 4) acts
    on the accelerator only; the brake pedal is a passive spring-damper.
    """

    travel_rad: float = Field(0.30, gt=0, description="full travel of either pedal")
    accelerator_stiffness_n_per_rad: float = Field(100.0, gt=0, description="K of eq. 5")
    accelerator_damping_n_s_per_rad: float = Field(2.0, ge=0, description="b of eq. 5")
    brake_stiffness_n_per_rad: float = Field(200.0, gt=0)
    brake_damping_n_s_per_rad: float = Field(3.0, ge=0)
    inertia_n_s2_per_rad: float = Field(0.1, gt=0, description="pedal plus foot")
    kh_release_n_per_rad2: float = Field(300.0, ge=0, description="eq. 4, S_p > S_target")
    kh_press_n_per_rad2: float = Field(30.0, ge=0, description="eq. 4, S_p < S_target")
    min_stiffness_n_per_rad: float = Field(1.0, gt=0, description="floor of K_hc")


class Dist(_Model):
    """A population distribution of one driver parameter, truncated to ``[lo, hi]``.

    ``lognormal``: median ``center``, log-standard deviation ``spread``;
    ``normal``: mean ``center``, standard deviation ``spread``.
    """

    kind: Literal["lognormal", "normal"] = "lognormal"
    center: float
    spread: float = Field(ge=0)
    lo: float
    hi: float

    @model_validator(mode="after")
    def _range(self) -> Dist:
        if not self.lo <= self.center <= self.hi:
            raise ValueError("center must lie in [lo, hi]")
        if self.kind == "lognormal" and self.lo <= 0:
            raise ValueError("a lognormal needs lo > 0")
        return self


def _d(kind: str, center: float, spread: float, lo: float, hi: float) -> Dist:
    return Dist(kind=kind, center=center, spread=spread, lo=lo, hi=hi)


class PopulationConfig(_Model):
    """Distributions of the synthetic participants' parameters (sources in README).

    Participant ``K`` (1-based) takes the ``K``-th draw of every parameter from a
    generator seeded by ``(seed, parameter name)``: the same person in every
    condition and run, whatever the population size.
    """

    seed: int = Field(1, ge=0, description="population seed")
    reaction_time_s: Dist = _d("lognormal", 0.9, 0.25, 0.5, 1.6)
    takeover_time_s: Dist = _d("lognormal", 1.6, 0.4, 0.8, 5.0)
    desired_speed_factor: Dist = _d("normal", 0.85, 0.1, 0.65, 1.15)
    time_headway_s: Dist = _d("lognormal", 1.5, 0.25, 0.9, 2.5)
    min_gap_m: Dist = _d("normal", 2.0, 0.3, 1.2, 3.0)
    max_accel_mps2: Dist = _d("normal", 1.0, 0.2, 0.6, 1.6)
    comfort_decel_mps2: Dist = _d("normal", 1.5, 0.3, 1.0, 2.5)
    anticipation: Dist = _d("normal", 0.5, 0.2, 0.0, 1.0)
    gap_error_rel: Dist = _d("lognormal", 0.05, 0.3, 0.01, 0.15)
    foot_stiffness_n_per_rad: Dist = _d("lognormal", 150.0, 0.5, 40.0, 600.0)
    alarm_ttc_s: Dist = _d("lognormal", 4.0, 0.2, 2.5, 6.0)
    pedal_noise_frac: Dist = _d("lognormal", 0.02, 0.3, 0.005, 0.06)
    attention_drift: Dist = _d("lognormal", 0.15, 0.3, 0.05, 0.4)
    cue_learning_rate_per_s: Dist = _d("lognormal", 1.0, 0.5, 0.1, 10.0)


class DriverConfig(_Model):
    """Constants shared by every synthetic driver (the varying ones are in the population)."""

    speed_error_inv_ttc: float = Field(0.01, ge=0, description="HDM sigma_r [1/s]")
    noise_correlation_s: float = Field(20.0, gt=0, description="HDM estimation-error memory")
    attention_correlation_s: float = Field(30.0, gt=0)
    pedal_noise_correlation_s: float = Field(1.0, gt=0)
    pedal_switch_s: float = Field(0.2, ge=0, description="foot transfer between pedals")
    foot_damping_ratio: float = Field(0.7, gt=0)
    idm_delta: float = Field(4.0, gt=0)
    stiffness_jnd: float = Field(0.2, ge=0, description="noticeable relative stiffening")
    min_desired_speed_factor: float = Field(0.5, gt=0, description="floor of learning")


class FailureConfig(_Model):
    """The silent automation failure (paper section III) and how the session ends."""

    enabled: bool = True
    time_s: float = Field(480.0, ge=0, description="haptic and automated only")
    observe_s: float = Field(15.0, gt=0, description="minimum-gap window after the failure")
    end_after_reaction_s: float = Field(5.0, ge=0, description="session end after the takeover")
    max_after_s: float = Field(30.0, gt=0, description="end if the driver never brakes")


class OutputConfig(_Model):
    """How run files are written."""

    chunk_steps: int = Field(
        1000, ge=0, description="trajectory rows per Parquet row group (0: one group)"
    )


class MetricsConfig(_Model):
    """Definitions of the paper's metrics (section IV)."""

    transient_s: float = Field(75.0, ge=0)
    standstill_speed_mps: float = Field(0.1, gt=0, description="below this a car stands")
    sustained_window_s: float = Field(30.0, gt=0)
    brake_threshold_frac: float = Field(0.05, gt=0, lt=1)
    idm_brake_decel_mps2: float = Field(
        0.5, gt=0, description="idm ego: a braking instance is a deceleration beyond this"
    )


class _Timing(_Model):
    """Session length, SUMO step and co-simulation sub-step, shared by every scenario."""

    seed: int = Field(1, ge=0)
    duration_s: float = Field(480.0, gt=0)
    step_length_s: float = Field(0.1, gt=0, le=1)
    substep_s: float = Field(0.02, gt=0, description="co-simulation sub-step (pedals, car)")

    @property
    def n_steps(self) -> int:
        return round(self.duration_s / self.step_length_s)

    @property
    def substeps(self) -> int:
        """Co-simulation sub-steps per SUMO step."""
        return round(self.step_length_s / self.substep_s)

    @model_validator(mode="after")
    def _timing(self) -> _Timing:
        n_steps = self.duration_s / self.step_length_s
        if abs(n_steps - round(n_steps)) > 1e-6:
            raise ValueError("duration_s must be a whole number of step_length_s")
        ratio = self.step_length_s / self.substep_s
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("substep_s must divide step_length_s")
        return self


class Scenario(_Timing):
    """A complete, validated session description."""

    name: str = "ring"
    condition: Condition = "automated"
    participant: int = Field(1, ge=1, description="participant of the population (1-based)")
    collision_action: Literal["stop", "continue"] = "stop"
    network: NetworkConfig = NetworkConfig()
    traffic: TrafficConfig = TrafficConfig()
    controller: ControllerConfig = ControllerConfig()
    vehicle: VehicleConfig = VehicleConfig()
    pedals: PedalConfig = PedalConfig()
    population: PopulationConfig = PopulationConfig()
    driver: DriverConfig = DriverConfig()
    failure: FailureConfig = FailureConfig()
    output: OutputConfig = OutputConfig()
    metrics: MetricsConfig = MetricsConfig()

    @property
    def ring_length_m(self) -> float:
        """Nominal ring circumference 2 pi R (the built loop is checked against it)."""
        return 2.0 * math.pi * self.network.radius_m

    def failure_in(self, condition: str) -> bool:
        """Whether the silent failure happens in ``condition`` (haptic and automated).

        It happens at ``failure.time_s`` if that is within ``duration_s``; the session
        then runs on past ``duration_s`` until the driver has taken over.
        """
        f = self.failure
        return f.enabled and f.time_s <= self.duration_s and condition in ("haptic", "automated")

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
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


def _read_yaml(path: Path, overrides: dict) -> object:
    """A YAML file's top level with ``overrides`` applied; one-line ScenarioError if bad."""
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
    return data


def load_scenario(path: str | Path, **overrides: object) -> Scenario:
    """Read a YAML scenario file; ``overrides`` replace top-level keys (e.g. ``seed``)."""
    path = Path(path)
    return scenario_from_dict(_read_yaml(path, overrides), str(path))


class HighwayNetConfig(_Model):
    """A straight highway with an on-ramp (:func:`sumo_net.highway.build_highway`)."""

    length_m: float = Field(5000.0, gt=0)
    lanes: int = Field(3, ge=1, le=6)
    speed_limit_mps: float = Field(33.33, gt=0)
    ramp_at_m: float = Field(2000.0, gt=0)
    accel_lane_m: float = Field(250.0, gt=0)


class HighwayTrafficConfig(_Model):
    """Open-road demand and the SUMO cars' vType (IDM, LC2013 lane changing)."""

    main_veh_per_hour: float = Field(5400.0, ge=0, description="flow entering the main road")
    ramp_veh_per_hour: float = Field(600.0, ge=0, description="flow entering at the on-ramp")
    accel_mps2: float = Field(1.0, gt=0)
    decel_mps2: float = Field(2.0, gt=0)
    tau_s: float = Field(1.2, gt=0)
    min_gap_m: float = Field(2.0, ge=0)
    length_m: float = Field(5.0, gt=0)
    speed_factor_dev: float = Field(0.1, ge=0, lt=0.5)
    sigma: float = Field(0.2, ge=0, le=1, description="SUMO driver imperfection")


class JamTriggerConfig(_Model):
    """A temporary slow-down of the car nearest ``position_m`` on the main road."""

    enabled: bool = True
    time_s: float = Field(300.0, ge=0)
    position_m: float = Field(4000.0, ge=0)
    speed_mps: float = Field(5.0, ge=0)
    duration_s: float = Field(20.0, gt=0)


class HighwayScenario(_Timing):
    """An open-road session: SUMO traffic with a share of equipped cars.

    Equipped cars take longitudinal control only (the chain of :mod:`hsc_cosim.chain`,
    one slot per car): automated, or a synthetic participant on a haptic or passive
    pedal; SUMO keeps their lane changes (LC2013).
    """

    kind: Literal["highway"] = "highway"
    name: str = "highway"
    duration_s: float = Field(900.0, gt=0)
    penetration: float = Field(0.05, ge=0, le=1, description="share of equipped cars")
    condition: Literal["manual", "haptic", "automated"] = "automated"
    participants: int = Field(24, ge=1, description="equipped car k gets participant k mod N")
    max_equipped: int = Field(400, ge=1, description="slots of the chain")
    network: HighwayNetConfig = HighwayNetConfig()
    traffic: HighwayTrafficConfig = HighwayTrafficConfig()
    jam_trigger: JamTriggerConfig = JamTriggerConfig()
    controller: ControllerConfig = ControllerConfig(u_mps=33.33)
    vehicle: VehicleConfig = VehicleConfig()
    pedals: PedalConfig = PedalConfig()
    population: PopulationConfig = PopulationConfig()
    driver: DriverConfig = DriverConfig()

    @model_validator(mode="after")
    def _consistent(self) -> HighwayScenario:
        if not self.network.ramp_at_m + self.network.accel_lane_m < self.network.length_m:
            raise ValueError("network.ramp_at_m: the on-ramp must lie on the road")
        return self


def scenario_kind(path: str | Path) -> str:
    """``highway`` if the YAML file says ``kind: highway``, else ``ring``."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return "ring"  # load_scenario reports the problem
    return "highway" if isinstance(data, dict) and data.get("kind") == "highway" else "ring"


def load_highway_scenario(path: str | Path, **overrides: object) -> HighwayScenario:
    """Read a highway YAML scenario (``kind: highway``); errors as :func:`load_scenario`."""
    path = Path(path)
    data = _read_yaml(path, overrides)
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: the top level must be a mapping of keys")
    try:
        return HighwayScenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{path}: {_one_line(err)}") from None
