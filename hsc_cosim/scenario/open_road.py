"""The schema of open roads: a highway this project builds (``kind: highway``) and a
user's own SUMO configuration (``kind: sumocfg``), with a share of SUMO's cars
equipped; what they share with the ring comes from :mod:`hsc_cosim.scenario.schema`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from hsc_cosim.scenario.conditions import ConditionName
from hsc_cosim.scenario.controllers import ControllerKindName
from hsc_cosim.scenario.schema import (
    MAX_DURATION_S,
    MAX_PARTICIPANTS,
    NAME_PATTERN,
    ControllerConfig,
    DriverConfig,
    HapticConfig,
    KeepConfig,
    PedalConfig,
    PopulationConfig,
    SchemaModel,
    SensorConfig,
    Timing,
    VehicleConfig,
)

OPEN_ROAD_RATES = (0.0, 0.01, 0.02, 0.05, 0.1)
"""The shares of equipped cars (``penetration``) a study of an open road runs unless told."""

RECORDING_PERIOD_S = 1.0
"""The default recording's period on every open road: every car's FCD every second
(measured to keep every metric within its 95 % half-width of the full recording,
``experiments/recording_rate.py``, docs/highway.md; the red-light counts read every step
apart, :class:`hsc_cosim.sumo.signals.SignalWatch`)."""


class OpenRoadOutputConfig(KeepConfig):
    """What an open road records, and which files it keeps."""

    recording: Literal["default", "all"] = Field(
        "default",
        description="default: every car every 1 s (the nearest whole number of steps); "
        "all: every car every step",
    )


class OpenRoadControllerConfig(ControllerConfig):
    """A highway's controller: U the highway's limit, the safety layer on."""

    u_mps: float = Field(33.33, gt=0, le=70, description="U where no lane limit applies")
    safety_decel_mps2: float = Field(3.0, ge=0, le=15, description="safety layer (0: off)")
    start_s: float = Field(
        0.0, ge=0, le=MAX_DURATION_S, description="the chains take over; SUMO drives before"
    )


class HighwayNetConfig(SchemaModel):
    """The road of a highway session.

    ``onramp``: a straight highway with an on-ramp
    (:func:`hsc_cosim.sumo_net.highway.build_highway`), fed by flows: the bottleneck case.
    ``ring``: a closed multi-lane ring of circumference ``length_m``
    (:func:`hsc_cosim.sumo_net.ring.build_ring`), filled at the start
    at ``traffic.density_veh_per_km_lane``: no bottleneck, nobody enters or leaves.
    """

    layout: Literal["onramp", "ring"] = "onramp"
    length_m: float = Field(5000.0, ge=500, le=200_000)
    lanes: int = Field(3, ge=1, le=6)
    lane_width_m: float = Field(3.5, ge=2.0, le=5.0, description="ring layout")
    speed_limit_mps: float = Field(33.33, gt=0, le=70)
    ramp_at_m: float = Field(2000.0, gt=0, le=200_000)
    accel_lane_m: float = Field(250.0, gt=0, le=5000)


class HighwayTrafficConfig(SchemaModel):
    """Open-road demand and the SUMO cars' vType (IDM, LC2013 lane changing)."""

    main_veh_per_hour: float = Field(5400.0, ge=0, le=20_000, description="main-road flow")
    ramp_veh_per_hour: float = Field(600.0, ge=0, le=5000, description="on-ramp flow")
    accel_mps2: float = Field(1.0, gt=0, le=10)
    decel_mps2: float = Field(2.0, gt=0, le=15)
    tau_s: float = Field(1.2, gt=0, le=10)
    min_gap_m: float = Field(2.0, ge=0, le=50)
    length_m: float = Field(5.0, gt=0, le=30)
    speed_factor_dev: float = Field(0.1, ge=0, lt=0.5)
    density_veh_per_km_lane: float = Field(35.0, gt=0, le=140, description="ring layout")
    placement_jitter_m: float = Field(3.0, ge=0, le=50, description="ring layout: +- m")


class JamTriggerConfig(SchemaModel):
    """A temporary slow-down of the car nearest ``position_m`` on the main road."""

    enabled: bool = True
    time_s: float = Field(300.0, ge=0, le=MAX_DURATION_S)
    position_m: float = Field(4000.0, ge=0, le=100_000)
    speed_mps: float = Field(5.0, ge=0, le=70)
    duration_s: float = Field(20.0, gt=0, le=MAX_DURATION_S)


class OpenRoadMetricsConfig(SchemaModel):
    """The highway metrics' window and stop-and-go threshold
    (:func:`hsc_cosim.metrics.open_road.open_road_metrics`)."""

    warmup_s: float = Field(120.0, ge=0, le=MAX_DURATION_S, description="metrics start here")
    slow_mps: float = Field(10.0, gt=0, le=70, description="stop-and-go: slower than this")
    emissions: bool = Field(True, description="SUMO's edge emissions (fuel; a fifth of its step)")


class OpenRoadFailureConfig(SchemaModel):
    """A silent failure of every equipped car's gap sensor at once (paper section III at
    highway speed): from ``time_s`` the chains read a free road (1000 m) and the session
    runs on to its end. Manual drivers do not use the sensor; haptic drivers feel the
    pedal go soft; automated cars drive at ``U`` until they hit what is ahead."""

    enabled: bool = False
    time_s: float = Field(1200.0, ge=0, le=MAX_DURATION_S, description="the sensors fail")


class _OpenRoad(Timing):
    """What every open-road session has: SUMO traffic with a share of equipped cars.

    Equipped cars take longitudinal control only (the chain of :mod:`hsc_cosim.models.chain`,
    one slot per car): automated, or a synthetic participant on a haptic or passive
    pedal; SUMO keeps their lane changes.
    """

    duration_s: float = Field(900.0, gt=0, le=MAX_DURATION_S)
    penetration: float = Field(0.05, ge=0, le=1, description="share of equipped cars")
    condition: ConditionName = Field("automated", description="idm: SUMO drives the equipped too")

    @field_validator("penetration")
    @classmethod
    def _no_negative_zero(cls, value: float) -> float:
        return value + 0.0  # -0.0 is 0.0: one rate, one name

    participants: int = Field(24, ge=1, le=MAX_PARTICIPANTS, description="car k: k mod N")
    max_equipped: int = Field(400, ge=1, le=5000, description="slots of the chain")
    metrics: OpenRoadMetricsConfig = OpenRoadMetricsConfig()
    controller: OpenRoadControllerConfig = OpenRoadControllerConfig()
    failure: OpenRoadFailureConfig = OpenRoadFailureConfig()
    sensor: SensorConfig = SensorConfig()
    vehicle: VehicleConfig = VehicleConfig()
    pedals: PedalConfig = PedalConfig()
    haptic: HapticConfig = HapticConfig()
    population: PopulationConfig = PopulationConfig()
    driver: DriverConfig = DriverConfig()
    output: OpenRoadOutputConfig = OpenRoadOutputConfig()

    @model_validator(mode="after")
    def _failure_in_session(self) -> _OpenRoad:
        self.sensor.check(self.substep_s)
        if self.failure.enabled and not self.controller.start_s <= self.failure.time_s < (
            self.start_s + self.duration_s
        ):
            raise ValueError(
                "failure.time_s: must lie between controller.start_s and the session's end"
            )
        return self

    @property
    def start_s(self) -> float:
        """SUMO's time at the session's first step (a configuration's ``begin``)."""
        return 0.0

    @property
    def recording_period_s(self) -> float:
        """The trajectories' period: every step with ``output.recording: all``, else the
        whole number of steps nearest :data:`RECORDING_PERIOD_S` (at least one)."""
        if self.output.recording == "all":
            return self.step_length_s
        steps = max(1, round(RECORDING_PERIOD_S / self.step_length_s))
        return round(steps * self.step_length_s, 9)


class HighwayScenario(_OpenRoad):
    """An open-road session on a road the tool builds (``network.layout``)."""

    kind: Literal["highway"] = "highway"
    name: str = Field("highway", pattern=NAME_PATTERN)
    network: HighwayNetConfig = HighwayNetConfig()
    traffic: HighwayTrafficConfig = HighwayTrafficConfig()
    jam_trigger: JamTriggerConfig = JamTriggerConfig()

    @model_validator(mode="after")
    def _consistent(self) -> HighwayScenario:
        n = self.network
        if n.layout == "onramp" and not n.ramp_at_m + n.accel_lane_m < n.length_m:
            raise ValueError("network.ramp_at_m: the on-ramp must lie on the road")
        if self.jam_trigger.enabled and self.jam_trigger.position_m > n.length_m:
            raise ValueError("jam_trigger.position_m: beyond the end of the road")
        t = self.traffic
        most = 1000.0 / (t.length_m + t.min_gap_m)  # bumper to bumper, minGap apart
        if n.layout == "ring" and t.density_veh_per_km_lane > most:
            raise ValueError(
                f"traffic.density_veh_per_km_lane: {t.density_veh_per_km_lane:g} "
                f"cars per km and lane do not fit: at most {most:.1f}, each taking "
                f"length_m + min_gap_m = {t.length_m + t.min_gap_m:g} m"
            )
        return self


class EquippedConfig(SchemaModel):
    """Which departing vehicles of a SUMO configuration may carry the chain: those of
    these vType ids (empty: any) and of these SUMO vehicle classes (empty: any); of
    them a share ``penetration``, drawn per vehicle id
    (:func:`hsc_cosim.scenario.sumocfg.equipped`)."""

    types: tuple[str, ...] = ()
    classes: tuple[str, ...] = ("passenger",)


class NetworkMetricsConfig(OpenRoadMetricsConfig):
    """The metrics of a SUMO configuration's network; ``route``: the edges, in driving
    order, of the time-space figure (``time_space.png`` in the run directory)."""

    route: tuple[str, ...] = ()


class NetworkControllerConfig(OpenRoadControllerConfig):
    """The controller on a configuration's network: the PI with saturation of Stern et al.
    (2018), as ``net osm`` writes it (the open road's wave damper, ``docs/networks.md``)."""

    kind: ControllerKindName = "pi_saturation"


class SumocfgScenario(_OpenRoad):
    """A researcher's own SUMO scenario (its ``.sumocfg``) with a share of equipped cars.

    ``sumocfg`` is relative to the scenario file. The configuration's own options (step
    length, begin and end, seed, routing, teleporting) are the defaults of ``step_length_s``,
    ``duration_s`` (end minus begin) and ``seed``; what the scenario sets wins.
    """

    kind: Literal["sumocfg"] = "sumocfg"
    name: str = Field("sumocfg", pattern=NAME_PATTERN)
    sumocfg: str = Field(description="the SUMO configuration, relative to the scenario file")
    begin_s: float = Field(0.0, ge=0, le=MAX_DURATION_S, description="the cfg's begin")
    equipped: EquippedConfig = EquippedConfig()
    metrics: NetworkMetricsConfig = NetworkMetricsConfig()
    controller: NetworkControllerConfig = NetworkControllerConfig()

    @property
    def start_s(self) -> float:
        return self.begin_s


OpenRoadScenario = HighwayScenario | SumocfgScenario
