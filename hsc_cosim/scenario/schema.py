"""Scenario schema: YAML is loaded once into frozen, strictly validated models.

Every parameter of a session lives here, with its SI unit in its name. Loading is
strict: a duplicate key, an unknown key, a value of the wrong type (no coercion: ``"60"``
is not a number, ``true`` is not a seed), a non-finite or out-of-range number, an empty
file or a YAML anchor fails with :class:`ScenarioError`, whose message is one line
naming the file (or the command-line flag that set the value), the key and the problem.
Every number has physical bounds, so no accepted scenario can overflow or exhaust memory.
"""

from __future__ import annotations

import math
import os
from typing import ClassVar, Literal

# pydantic looks for plugins in every installed distribution's entry points (importlib.
# metadata, 30 ms of each start here); the scenarios use none
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "1")
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hsc_cosim.scenario.conditions import CONDITIONS, ConditionName
from hsc_cosim.scenario.controllers import (
    FOLLOWER_STOPPER_D_MPS2,
    FOLLOWER_STOPPER_DX0_M,
    ControllerKindName,
)

MAX_SEED = 2**31 - 1  # SUMO's --seed is a C int


MAX_DURATION_S = 86_400.0  # one simulated day per session


MAX_PARTICIPANTS = 10_000


MAX_SUBSTEPS = 1000  # co-simulation sub-steps per SUMO step


MAX_FILE_BYTES = 1_000_000


NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"  # a directory name, never a path


EIDM_ATTRIBUTES = (
    "stepping",
    "tpreview",
    "tPersDrive",
    "treaction",
    "tPersEstimate",
    "ccoolness",
    "sigmaleader",
    "sigmagap",
    "sigmaerror",
    "jerkmax",
    "epsilonacc",
    "taccmax",
    "Mflatness",
    "Mbegin",
    "actionStepLength",
)
"""SUMO's EIDM vType attributes beyond those of every IDM (SUMOXMLDefinitions, SUMO 1.28)
that act: ``vehdynamics`` and ``maxvehpreview`` are read by SUMO and change nothing
(identical trajectories at 1, 2 and 3; ``experiments/key_audit.py``), so they are refused."""


class ScenarioError(ValueError):
    """A scenario file or override that cannot be used; the message is a single line."""


class SchemaModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class NetworkConfig(SchemaModel):
    """The ring road (paper section III: radius 42 m, single lane).

    From a radius of 28 m on the built loop is within 0.1 % of ``2 pi R`` for 1-4 lanes;
    smaller rings get netconvert's junction geometry wrong.
    """

    radius_m: float = Field(42.0, ge=28, le=5000)
    lanes: int = Field(1, ge=1, le=4)
    lane_width_m: float = Field(3.2, ge=2, le=6)
    speed_limit_mps: float = Field(7.0, gt=0, le=70)
    arc_points: int = Field(64, ge=8, le=4096, description="shape points per half circle")


class TrafficConfig(SchemaModel):
    """The SUMO-driven traffic cars (IDM family) and their initial placement."""

    n_vehicles: int = Field(20, ge=1, le=2000)
    car_follow_model: Literal["IDM", "EIDM"] = "IDM"
    accel_mps2: float = Field(0.835, gt=0, le=10)
    decel_mps2: float = Field(1.5, gt=0, le=15)
    emergency_decel_mps2: float = Field(9.0, gt=0, le=15)
    tau_s: float = Field(1.0, gt=0, le=10)
    min_gap_m: float = Field(2.0, ge=0, le=50)
    length_m: float = Field(5.0, gt=0, le=30)
    delta: float = Field(4.0, gt=0, le=20, description="IDM acceleration exponent")
    speed_factor_dev: float = Field(0.02, ge=0, lt=0.5, description="std of speedFactor")
    accel_dev_mps2: float = Field(0.01, ge=0, le=5, description="per-car std of accel")
    placement: Literal["bunched", "uniform"] = "bunched"
    bunched_spacing_m: float = Field(7.5, gt=0, le=100, description="front-to-front spacing")
    uniform_perturbation_m: float = Field(1.0, ge=0, le=100, description="std of the jitter")
    eidm_params: dict[str, float] = Field(
        default_factory=dict,
        description="extra EIDM vType attributes (e.g. treaction, stepping), passed to SUMO",
    )
    awareness: float = Field(
        1.0, ge=0.1, le=1, description="SUMO driverstate device's awareness (1: no device)"
    )

    @field_validator("eidm_params")
    @classmethod
    def _attribute_names(cls, value: dict[str, float]) -> dict[str, float]:
        bad = [
            k
            for k in value
            if k not in EIDM_ATTRIBUTES and k not in ("vehdynamics", "maxvehpreview")
        ]
        if bad:
            raise ValueError(
                f"{bad[0]!r} is not one of SUMO's EIDM attributes (the common "
                "vType ones are keys of traffic.*)"
            )
        if "vehdynamics" in value or "maxvehpreview" in value:
            raise ValueError(
                "vehdynamics and maxvehpreview change nothing in SUMO's EIDM "
                "(identical trajectories, measured)"
            )
        if any(abs(v) > 1e6 for v in value.values()):
            raise ValueError("values must lie in [-1e6, 1e6]")
        return value

    @model_validator(mode="after")
    def _eidm_only(self) -> TrafficConfig:
        if self.eidm_params and self.car_follow_model != "EIDM":
            raise ValueError("traffic.eidm_params: needs car_follow_model EIDM")
        return self


class PidConfig(SchemaModel):
    """Gains of one PID of the pedal controller (paper section II-A)."""

    kp: float = Field(ge=-1000, le=1000)
    ki: float = Field(ge=-1000, le=1000)
    kd: float = Field(ge=-1000, le=1000)


class ControllerConfig(SchemaModel):
    """The target-speed law (the paper's FollowerStopper, eq. 1-2, or another of
    :mod:`hsc_cosim.models.controllers`), its safety layer and the pedal controller (eq. 3)."""

    kind: ControllerKindName = "follower_stopper"
    u_mps: float = Field(7.0, gt=0, le=70, description="U, the FollowerStopper's maximum speed")
    window_s: float = Field(
        60.0, gt=0, le=3600, description="adaptive U and PI: the mean speed's window"
    )
    u_margin_mps: float = Field(1.0, ge=-10, le=20, description="adaptive U: mean speed + this")
    pi_gaps_m: tuple[float, float] = Field((7.0, 30.0), description="PI: g_l, g_u")
    pi_catch_mps: float = Field(1.0, ge=0, le=10, description="PI: v_catch")
    pi_gamma_m: float = Field(2.0, gt=0, le=100, description="PI: the blending distance")
    pi_safe_gap_m: float = Field(4.0, ge=0, le=100, description="PI: the least gap_s")
    safety_decel_mps2: float = Field(
        0.0, ge=0, le=15, description="safety layer's braking (0: off, the paper's ring)"
    )
    safety_reaction_s: float = Field(0.5, ge=0, le=5)
    safety_min_gap_m: float = Field(2.0, ge=0, le=50)
    dx0_m: tuple[float, float, float] = FOLLOWER_STOPPER_DX0_M
    d_mps2: tuple[float, float, float] = FOLLOWER_STOPPER_D_MPS2
    headway_s: float = Field(
        0.0, ge=0, le=10, description="headway_follower_stopper: thresholds grow by headway_s * v"
    )
    coast_band_mps: float = Field(0.25, ge=0, le=10)
    accel_pid: PidConfig = PidConfig(kp=1.0, ki=0.01, kd=0.05)
    brake_pid: PidConfig = PidConfig(kp=0.7, ki=-0.04, kd=0.1)
    pedal_servo_tau_s: float = Field(0.05, ge=0, le=10, description="active-pedal position lag")
    target: str = Field(
        "",
        max_length=200,
        description="plugin: the law, module:Class or an hsc_cosim.controllers entry point",
    )
    params: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="plugin: the law's keyword arguments"
    )
    rate: Literal["step", "substep"] = Field(
        "step", description="plugin: the law is called every SUMO step or every sub-step"
    )
    timeout_s: float = Field(
        10.0, gt=0, le=3600, description="plugin: longest wall time of one call (else it hangs)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> ControllerConfig:
        if not (0 <= self.dx0_m[0] < self.dx0_m[1] < self.dx0_m[2] <= 1000):
            raise ValueError("controller.dx0_m: must increase strictly, within [0, 1000] m")
        if not all(0 < d <= 50 for d in self.d_mps2):
            raise ValueError("controller.d_mps2: must lie in (0, 50] m/s²")
        if not 0 <= self.pi_gaps_m[0] < self.pi_gaps_m[1] <= 1000:
            raise ValueError("controller.pi_gaps_m: g_l < g_u, within [0, 1000] m")
        if bool(self.target) != (self.kind == "plugin"):
            raise ValueError("controller.target: given exactly with controller.kind: plugin")
        if self.params and self.kind != "plugin":
            raise ValueError("controller.params: the keyword arguments of a plugin law only")
        if (self.headway_s > 0) != (self.kind == "headway_follower_stopper"):
            raise ValueError(
                "controller.headway_s: above 0 exactly with controller.kind: "
                "headway_follower_stopper"
            )
        return self


class SensorConfig(SchemaModel):
    """The automation's gap sensor (a radar): what the controller reads of the gap and
    of the leader's speed (the ego's speed plus the range rate).

    Every ``period_s`` (a whole number of sub-steps; 0: every sub-step) a new reading:
    the true gap and leader speed plus independent normal errors of standard deviation
    ``range_noise_m`` and ``range_rate_noise_mps``; between readings the last one is held.
    All zero (the default): an ideal sensor, the truth every sub-step.
    """

    range_noise_m: float = Field(0.0, ge=0, le=10, description="std of the range reading")
    range_rate_noise_mps: float = Field(0.0, ge=0, le=10, description="std of the range rate")
    period_s: float = Field(0.0, ge=0, le=1, description="cycle (0: every sub-step)")

    @property
    def noisy(self) -> bool:
        return self.range_noise_m > 0 or self.range_rate_noise_mps > 0

    def every(self, substep_s: float) -> int:
        """Sub-steps per reading."""
        return max(round(self.period_s / substep_s), 1)

    def check(self, substep_s: float) -> None:
        ratio = self.period_s / substep_s
        if self.period_s > 0 and abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("sensor.period_s: must be a whole number of substep_s")


RING_ENGINE_BRAKE_N = 250.0
"""The ring's car: the paper's simulator has an accelerator and a brake pedal only, so its
car has an automatic gearbox, whose torque converter passes little engine braking at the
ring's speeds (calibrated on population seeds 31-40 with Stern et al.'s braking events on
traffic seeds 1-50: docs/fidelity.md); the open roads keep the 900 N of a car coasting in a
low gear."""


class VehicleConfig(SchemaModel):
    """The ego car: body, powertrain and brakes (passenger-car defaults)."""

    length_m: float = Field(5.0, gt=0, le=30)
    min_gap_m: float = Field(2.0, ge=0, le=50, description="SUMO minGap of the ego vType")
    max_speed_mps: float = Field(40.0, gt=0, le=100, description="SUMO maxSpeed of the ego")
    mass_kg: float = Field(1500.0, ge=100, le=60_000)
    max_power_w: float = Field(80_000.0, gt=0, le=2e6)
    max_drive_force_n: float = Field(4500.0, gt=0, le=1e6, description="lowest-gear force")
    tyre_mu: float = Field(0.9, gt=0, le=2)
    driven_axle_load_share: float = Field(0.6, gt=0, le=1)
    max_brake_decel_mps2: float = Field(9.0, gt=0, le=15)
    engine_brake_force_n: float = Field(900.0, ge=0, le=1e5, description="above the ref speed")
    engine_brake_ref_speed_mps: float = Field(2.0, gt=0, le=50)
    rolling_resistance: float = Field(0.012, ge=0, le=0.5)
    drag_area_m2: float = Field(0.7, ge=0, le=20, description="Cd * frontal area")
    air_density_kgpm3: float = Field(1.2, ge=0, le=5)
    drive_lag_s: float = Field(0.15, ge=0, le=10)
    brake_lag_s: float = Field(0.10, ge=0, le=10)


class PedalConfig(SchemaModel):
    """Pedal mechanics (paper eq. 4-5). ``S`` is a pedal angle in rad, ``K`` in N/rad.

    The pedal fraction used everywhere else is ``S / travel_rad``. Feedback (eq. 4) acts
    on the accelerator only; the brake pedal is a passive spring-damper.
    """

    travel_rad: float = Field(0.30, gt=0, le=1.5, description="full travel of either pedal")
    accelerator_stiffness_n_per_rad: float = Field(100.0, gt=0, le=1e5, description="K, eq. 5")
    accelerator_damping_n_s_per_rad: float = Field(2.0, ge=0, le=1e4, description="b, eq. 5")
    brake_stiffness_n_per_rad: float = Field(200.0, gt=0, le=1e5)
    brake_damping_n_s_per_rad: float = Field(3.0, ge=0, le=1e4)
    inertia_n_s2_per_rad: float = Field(0.1, ge=1e-3, le=100, description="pedal plus foot")
    kh_release_n_per_rad2: float = Field(300.0, ge=0, le=1e6, description="eq. 4, S_p > S_t")
    kh_press_n_per_rad2: float = Field(30.0, ge=0, le=1e6, description="eq. 4, S_p < S_t")
    min_stiffness_n_per_rad: float = Field(1.0, gt=0, le=1e5, description="floor of K_hc")


class HapticConfig(SchemaModel):
    """The haptic pedal's feedback law: the paper's stiffness feedback (``builtin``,
    eq. 4 with ``pedals.kh_*``) or a user's law (``plugin``,
    :mod:`hsc_cosim.models.haptic_laws`): the pedal's target, its stiffness and an added
    force from the automation's command, for every haptic car at once."""

    kind: Literal["builtin", "plugin"] = Field(
        "builtin", description="builtin: eq. 4 with pedals.kh_*; plugin: a user's law"
    )
    target: str = Field(
        "",
        max_length=200,
        description="plugin: the law, module:Class or an hsc_cosim.haptic_laws entry point",
    )
    params: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="plugin: the law's keyword arguments"
    )
    rate: Literal["step", "substep"] = Field(
        "step", description="plugin: the law is called every SUMO step or every sub-step"
    )
    timeout_s: float = Field(
        10.0, gt=0, le=3600, description="plugin: longest wall time of one call (else it hangs)"
    )

    @model_validator(mode="after")
    def _plugin_only(self) -> HapticConfig:
        if bool(self.target) != (self.kind == "plugin"):
            raise ValueError("haptic.target: given exactly with haptic.kind: plugin")
        if self.params and self.kind != "plugin":
            raise ValueError("haptic.params: the keyword arguments of a plugin law only")
        return self


def _normal_cdf(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


class Dist(SchemaModel):
    """A population distribution of one driver parameter, truncated to ``[lo, hi]``.

    ``lognormal``: median ``center``, log-standard deviation ``spread``;
    ``normal``: mean ``center``, standard deviation ``spread``. ``spread`` 0 or
    ``lo == hi`` fixes the parameter at ``center``. The range must hold at least
    :attr:`MIN_MASS` of the untruncated distribution, so rejection sampling ends.
    """

    MIN_MASS: ClassVar[float] = 1e-3

    kind: Literal["lognormal", "normal"] = "lognormal"
    center: float = Field(ge=-1e6, le=1e6)
    spread: float = Field(ge=0, le=10)
    lo: float = Field(ge=-1e6, le=1e6)
    hi: float = Field(ge=-1e6, le=1e6)

    @property
    def fixed(self) -> bool:
        return self.spread == 0 or self.lo == self.hi

    def mass(self) -> float:
        """Probability of the untruncated distribution inside ``[lo, hi]``."""
        if self.fixed:
            return 1.0
        f = math.log if self.kind == "lognormal" else float
        c = f(self.center)
        return _normal_cdf((f(self.hi) - c) / self.spread) - _normal_cdf(
            (f(self.lo) - c) / self.spread
        )

    @model_validator(mode="after")
    def _range(self) -> Dist:
        if not self.lo <= self.center <= self.hi:
            raise ValueError("center must lie in [lo, hi]")
        if self.kind == "lognormal" and self.lo <= 0:
            raise ValueError("a lognormal needs lo > 0")
        if self.mass() < self.MIN_MASS:
            raise ValueError(
                f"[lo, hi] holds {self.mass():.1e} of the distribution (at least "
                f"{self.MIN_MASS:g} needed to sample it)"
            )
        return self


def _d(kind: str, center: float, spread: float, lo: float, hi: float) -> Dist:
    return Dist(kind=kind, center=center, spread=spread, lo=lo, hi=hi)


class PopulationConfig(SchemaModel):
    """Distributions of the synthetic participants' parameters (sources in README).

    Participant ``K`` (1-based) takes the ``K``-th draw of every parameter from a
    generator seeded by ``(seed, parameter name)``: the same person in every
    condition and run, whatever the population size.
    """

    seed: int = Field(1, ge=0, le=MAX_SEED, description="population seed")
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
    cue_learning_rate_per_s: Dist = _d("lognormal", 4.0, 0.5, 0.2, 20.0)
    haptic_reaction_s: Dist = _d("lognormal", 0.3, 0.25, 0.15, 0.6)
    action_threshold_mps2: Dist = _d("normal", 0.0, 0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _physical(self) -> PopulationConfig:
        bounds = {  # parameter: the range any participant's value must lie in
            "reaction_time_s": (0.05, 5.0),
            "takeover_time_s": (0.1, 30.0),
            "desired_speed_factor": (0.1, 3.0),
            "time_headway_s": (0.1, 10.0),
            "min_gap_m": (0.0, 50.0),
            "max_accel_mps2": (0.05, 10.0),
            "comfort_decel_mps2": (0.05, 15.0),
            "anticipation": (0.0, 2.0),
            "gap_error_rel": (0.0, 1.0),
            "foot_stiffness_n_per_rad": (0.0, 1e5),
            "alarm_ttc_s": (0.1, 60.0),
            "pedal_noise_frac": (0.0, 1.0),
            "attention_drift": (0.0, 1.0),
            "cue_learning_rate_per_s": (0.0, 1000.0),
            "haptic_reaction_s": (0.02, 3.0),
            "action_threshold_mps2": (0.0, 5.0),
        }
        for name, (lo, hi) in bounds.items():
            d = getattr(self, name)
            if d.lo < lo or d.hi > hi:
                raise ValueError(f"population.{name}: [lo, hi] must lie within [{lo:g}, {hi:g}]")
        return self


class DriverConfig(SchemaModel):
    """Constants shared by every synthetic driver (the varying ones are in the population)."""

    speed_error_inv_ttc: float = Field(0.01, ge=0, le=1, description="HDM sigma_r [1/s]")
    noise_correlation_s: float = Field(20.0, ge=0.01, le=3600, description="HDM error memory")
    attention_correlation_s: float = Field(30.0, ge=0.01, le=3600)
    pedal_noise_correlation_s: float = Field(1.0, ge=0.01, le=3600)
    pedal_switch_s: float = Field(0.2, ge=0, le=5, description="foot transfer between pedals")
    foot_damping_ratio: float = Field(0.7, gt=0, le=10)
    idm_delta: float = Field(4.0, gt=0, le=20)
    stiffness_jnd: float = Field(0.2, ge=0, le=10, description="noticeable relative stiffening")
    min_desired_speed_factor: float = Field(0.5, gt=0, le=3, description="floor of learning")
    looming_braking: bool = Field(True, description="brake with the pedal when the leader looms")
    brake_for_leader_only: bool = Field(
        True,
        description="brake for what the leader demands; slow to the desired speed on the engine",
    )
    haptic_foot_stays: bool = Field(
        False, description="haptic: brake only when the leader looms, else release the pedal"
    )
    cue_learning: bool = Field(True, description="slow down after noticed stiffening")
    cue_recovery_rate_per_s: float = Field(
        0.0, ge=0, le=10, description="fading of the learned slowdown without pushback [1/s]"
    )


class FailureConfig(SchemaModel):
    """The silent automation failure (paper section III) and how the session ends."""

    enabled: bool = True
    time_s: float = Field(480.0, ge=0, le=MAX_DURATION_S, description="haptic, automated")
    observe_s: float = Field(15.0, gt=0, le=3600, description="minimum-gap window")
    end_after_reaction_s: float = Field(5.0, ge=0, le=3600, description="end after takeover")
    max_after_s: float = Field(30.0, gt=0, le=3600, description="end if the driver never brakes")

    @model_validator(mode="after")
    def _windows(self) -> FailureConfig:
        if self.observe_s > self.max_after_s:
            raise ValueError("failure.observe_s: longer than failure.max_after_s")
        return self


KeepName = Literal["all", "metrics"]
"""What a run keeps once its metrics are computed (``output.keep``)."""


class KeepConfig(SchemaModel):
    """What a run keeps: ``all`` its files, or ``metrics``: ``metrics.json``, ``run.json``
    and SUMO's log, every other file removed once the metrics are computed from it (its
    size and SHA-256 kept in ``run.json`` ``discarded``): a study of many sessions
    without their trajectories, which a replay or a recomputation then lacks."""

    keep: KeepName = Field("all", description="all: every file; metrics: no trajectories")


class OutputConfig(KeepConfig):
    """How run files are written, and which are kept."""

    chunk_steps: int = Field(
        1000, ge=0, le=1_000_000, description="trajectory rows per Parquet row group (0: one)"
    )


class MetricsConfig(SchemaModel):
    """Definitions of the paper's metrics (section IV)."""

    transient_s: float = Field(75.0, ge=0, le=MAX_DURATION_S)
    standstill_speed_mps: float = Field(0.1, gt=0, le=10, description="below this a car stands")
    sustained_window_s: float = Field(30.0, gt=0, le=MAX_DURATION_S)
    brake_threshold_frac: float = Field(0.05, gt=0, lt=1)


class Timing(SchemaModel):
    """Session length, SUMO step and co-simulation sub-step, shared by every scenario."""

    seed: int = Field(1, ge=0, le=MAX_SEED)
    duration_s: float = Field(480.0, gt=0, le=MAX_DURATION_S)
    step_length_s: float = Field(0.1, ge=0.001, le=1)
    substep_s: float = Field(0.02, gt=0, le=1, description="co-simulation sub-step")

    @property
    def n_steps(self) -> int:
        return round(self.duration_s / self.step_length_s)

    @property
    def substeps(self) -> int:
        """Co-simulation sub-steps per SUMO step."""
        return round(self.step_length_s / self.substep_s)

    @model_validator(mode="after")
    def _timing(self) -> Timing:
        n_steps = self.duration_s / self.step_length_s
        if n_steps < 1 - 1e-9:
            raise ValueError("duration_s: shorter than one step_length_s")
        if abs(n_steps - round(n_steps)) > 1e-6:
            raise ValueError("duration_s: must be a whole number of step_length_s")
        ratio = self.step_length_s / self.substep_s
        if ratio > MAX_SUBSTEPS:
            raise ValueError(f"substep_s: more than {MAX_SUBSTEPS} sub-steps per SUMO step")
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("substep_s: must divide step_length_s")
        return self


class RingScenario(Timing):
    """A complete, validated ring session description."""

    kind: Literal["ring"] = "ring"
    name: str = Field("ring", pattern=NAME_PATTERN, description="label and default directory")
    condition: ConditionName = "automated"
    participant: int = Field(1, ge=1, le=MAX_PARTICIPANTS, description="1-based")
    collision_action: Literal["stop", "continue"] = "stop"
    network: NetworkConfig = NetworkConfig()
    traffic: TrafficConfig = TrafficConfig()
    controller: ControllerConfig = ControllerConfig()
    sensor: SensorConfig = SensorConfig()
    vehicle: VehicleConfig = VehicleConfig(engine_brake_force_n=RING_ENGINE_BRAKE_N)
    pedals: PedalConfig = PedalConfig()
    haptic: HapticConfig = HapticConfig()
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
        return f.enabled and f.time_s <= self.duration_s and CONDITIONS[condition].failure

    @model_validator(mode="after")
    def _consistent(self) -> RingScenario:
        self.sensor.check(self.substep_s)
        t = self.traffic
        occupied_m = t.n_vehicles * (t.length_m + t.min_gap_m) + self.vehicle.length_m
        if occupied_m > self.ring_length_m:
            raise ValueError(
                f"traffic.n_vehicles: {t.n_vehicles + 1} cars need {occupied_m:.1f} m "
                f"but the ring is {self.ring_length_m:.1f} m"
            )
        longest = max(t.length_m, self.vehicle.length_m)
        if t.placement == "bunched" and t.bunched_spacing_m <= longest + t.min_gap_m:
            raise ValueError(  # SUMO 1.28 inserts none at exactly a car and its minGap
                f"traffic.bunched_spacing_m: SUMO inserts cars more than a car "
                f"and traffic.min_gap_m apart ({longest + t.min_gap_m:g} m)"
            )
        if self.vehicle.max_speed_mps != VehicleConfig().max_speed_mps:
            raise ValueError(
                "vehicle.max_speed_mps: does nothing on the ring (the chain's "
                "speed is set exactly; the car's top speed is its powertrain's: "
                "max_power_w, drag_area_m2); it acts on highways"
            )
        if t.placement == "bunched" and t.n_vehicles * t.bunched_spacing_m > self.ring_length_m:
            raise ValueError("traffic.bunched_spacing_m: the bunch is longer than the ring")
        return self
