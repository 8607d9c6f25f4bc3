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

import numpy as np

from hsc_cosim.models import driver as drv
from hsc_cosim.models.haptic_laws import PedalReadings, ask, load_haptic_law
from hsc_cosim.models.kernels import ahead_of_time, entry_point, njit
from hsc_cosim.models.pedal_sources import PedalInput
from hsc_cosim.models.plugins import (
    MEMORY,
    Deadline,
    PluginError,
    Readings,
    checked_speeds,
    load_law,
)
from hsc_cosim.models.powertrain import car_of
from hsc_cosim.models.slots import (
    AUTOMATED,
    BLOCK,
    DRIVER,
    EXTERNAL,
    FAILED_SENSOR_GAP_M,
    SIGNALS,
    SLOT,
    SLOT_KINDS,
    SUPERVISED,
    params_of,
)
from hsc_cosim.models.substep import actuate, automate, low_noise, targets, work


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
    refill = False
    for i in range(slots.shape[0]):
        s = slots[i]
        if not s.active:
            continue
        buf, nz, us, blk = delay[i], noise[i], used[i], blocks[i]
        gap, vl = gap_m[i], leader_speed_mps[i]
        for j in range(n_sub):
            t = t_s + j * c.dt_s
            acc_t, brk_t = targets(
                s, nz, us, blk, gap, vl, failed[i], u_mps[i], c, j == 0 and start
            )
            gap = work(s, buf, nz, us, blk, gap, vl, acc_t, brk_t, ext[i, 0], ext[i, 1], t, car, c)
        gap_m[i] = gap
        refill = low_noise(us, reserve) or refill
    return refill


class Chain:
    """The chain of ``n_slots`` equipped cars; ``slots[name]`` is a signal by slot.

    Parameters
    ----------
    scn : RingScenario, HighwayScenario or SumocfgScenario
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
        self.kernel = "none"  # which compiled it (run.json): none until its first call
        c = scn.controller
        self.law = load_law(c.target, c.params) if c.kind == "plugin" else None
        self.law_target, self.law_every_substep = c.target, c.rate == "substep"
        self._deadline = Deadline(c.target, c.timeout_s) if self.law is not None else None
        self.memory = np.zeros((n_slots, MEMORY))
        self._seated = np.zeros(n_slots, dtype=bool)  # since the law's last call
        self._law_cars: tuple | None = None  # whose controller runs (cached)
        self._haptic_cars: np.ndarray | None = None  # who feels a haptic pedal (cached)
        self._news = False  # a car seated since the law's last call
        self._speed_mps, self._law_cmd_mps = self.slots["speed_mps"], self.slots["law_cmd_mps"]
        h = scn.haptic
        self.haptic_law = load_haptic_law(h.target, h.params) if h.kind == "plugin" else None
        self._haptic_deadline = (
            Deadline(h.target, h.timeout_s, "haptic", "feedback") if self.haptic_law else None
        )
        self.haptic_target, self.haptic_every_substep = h.target, h.rate == "substep"
        self.haptic_memory = np.zeros((n_slots, MEMORY))
        self._haptic_seated = np.zeros(n_slots, dtype=bool)
        self._entries: dict[str, Callable] = {}  # the split sub-step's kernels, compiled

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
        s["kind"] = SLOT_KINDS[kind]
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
        self.memory[slot], self._seated[slot] = 0.0, True
        self._law_cars, self._haptic_cars, self._news = None, None, True
        self.haptic_memory[slot], self._haptic_seated[slot] = 0.0, True
        s["haptic_stiffness_n_per_rad"] = self.c.k_acc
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
        s["desired_speed_mps"] = s["own_desired_speed_mps"] = p.desired_speed_factor * limit
        s["min_desired_speed_mps"] = min(self._min_desired_factor * limit, s["desired_speed_mps"])
        s["foot_b_acc"] = drv.foot_damping.py_func(c.k_acc, c.b_acc, p.foot_stiffness_n_per_rad, c)
        s["foot_b_brk"] = drv.foot_damping.py_func(c.k_brk, c.b_brk, p.foot_stiffness_n_per_rad, c)

    def deactivate(self, slot: int | np.ndarray) -> None:
        self.slots["active"][slot] = False
        self._law_cars = self._haptic_cars = None

    def _cars_of_law(self) -> tuple[np.ndarray | slice, np.ndarray]:
        """The slots whose controller runs, as an index (a slice when they are
        consecutive: the readings are then cut, not gathered) and as an array."""
        s = self.slots
        car = np.flatnonzero(s["active"] & s["controller"])
        if car.size and car[-1] - car[0] == car.size - 1:
            return slice(int(car[0]), int(car[-1]) + 1), car
        return car, car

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

        ``start``: the first of them begins a SUMO step. A plugin law is asked first
        (``controller.rate: step``) or before each sub-step (``substep``), a plugin haptic
        law between the automation and the pedals of its sub-steps
        (:meth:`_split_substeps`); the noise is refilled after the ``n_sub`` sub-steps
        either way, so the draws are the same.
        """
        failed = self._no_failure if failed is None else failed
        u = self._u if u_mps is None else u_mps
        if self.feels_haptic_law:
            refill = self._split_substeps(t_s, gap_m, leader_speed_mps, failed, u, n_sub, start)
            if refill:
                self._refill(self.substeps)
            return
        refill = False
        if self.law is None or not self.law_every_substep:
            if self.law is not None and start:
                self._ask_law(t_s, gap_m, leader_speed_mps, failed, u)
            refill = self._advance_slots(t_s, gap_m, leader_speed_mps, failed, u, n_sub, start)
        else:
            for j in range(n_sub):
                t = t_s + j * self.dt_s
                self._ask_law(t, gap_m, leader_speed_mps, failed, u)
                one = self._advance_slots(
                    t, gap_m, leader_speed_mps, failed, u, 1, start and j == 0
                )
                refill = refill or one
        if refill:
            self._refill(self.substeps)

    def _felt(self) -> np.ndarray:
        """The active haptic cars' slots (cached until a car is seated or freed)."""
        if self._haptic_cars is None:
            s = self.slots
            self._haptic_cars = np.flatnonzero(s["active"] & s["haptic"])
        return self._haptic_cars

    @property
    def feels_haptic_law(self) -> bool:
        """Whether a plugin haptic law acts: it is set and a haptic car is active."""
        return self.haptic_law is not None and self._felt().size > 0

    @property
    def python_laws(self) -> bool:
        """Whether a user's law is asked from Python between the sub-steps' kernel calls:
        a target-speed law every sub-step, or a haptic law a car feels (a target-speed
        law asked once a step is asked before them)."""
        return (self.law is not None and self.law_every_substep) or self.feels_haptic_law

    def _split_substeps(self, t_s, gap_m, leader_speed_mps, failed, u, n_sub, start) -> bool:
        """The sub-steps with a plugin haptic law: where it is due, each sub-step is two
        kernel calls (:func:`automate`, :func:`actuate`) around the law, which reads
        the sub-step's command as the built-in law does; between them the sub-steps run
        in one call (:func:`advance`) with its answer held. Whether to refill the noise."""
        refill, j, dt, t_s = False, 0, self.dt_s, float(t_s)
        every = self.law_every_substep or self.haptic_every_substep
        # the kernels' entry points take the first call's types: the readings as arrays
        leader_speed_mps = np.ascontiguousarray(leader_speed_mps, dtype=float)
        failed, u = np.ascontiguousarray(failed, dtype=bool), np.ascontiguousarray(u, dtype=float)
        slots, noise, used, blocks, c = self.slots, self.noise, self.used, self.blocks, self.c
        while j < n_sub:
            t = t_s + j * dt
            first = start and j == 0
            if self.law is not None and (self.law_every_substep or first):
                self._ask_law(t, gap_m, leader_speed_mps, failed, u)
            if self.haptic_every_substep or first:
                self._kernel(
                    automate,
                    slots,
                    noise,
                    used,
                    blocks,
                    gap_m,
                    leader_speed_mps,
                    failed,
                    u,
                    c,
                    first,
                )
                self._ask_haptic_law(t)
                one = self._kernel(
                    actuate,
                    slots,
                    self.delay,
                    noise,
                    used,
                    blocks,
                    gap_m,
                    leader_speed_mps,
                    self.ext,
                    t,
                    self.substeps,
                    self.car,
                    c,
                )
                j += 1
            else:  # the law's answer held until it is due again
                m = 1 if every else n_sub - j
                one = self._advance_slots(t, gap_m, leader_speed_mps, failed, u, m, first)
                j += m
            refill = refill or one
        return refill

    def _kernel(self, kernel, *args):
        """``kernel(*args)``, through its compiled entry point after the first call (the
        same types every call; numba's dispatcher would resolve them each time)."""
        fn = self._entries.get(kernel.__name__)
        if fn is not None:
            return fn(*args)
        out = kernel(*args)
        self._entries[kernel.__name__] = entry_point(kernel, *args)
        self.kernel = "numba"  # the split sub-step's kernels are not compiled ahead of time
        return out

    def _ask_haptic_law(self, t_s: float) -> None:
        """The haptic law's target, stiffness and force for every active haptic car, left
        in the slots (the kernel's pedals read them); :class:`PluginError` for an answer
        out of range (:func:`hsc_cosim.models.haptic_laws.checked_feedback`)."""
        s, c = self.slots, self.c
        cars = self._felt()
        if cars.size == 0:
            return
        external = s["kind"][cars] == EXTERNAL  # a live or recorded pedal: its position now
        readings = PedalReadings(
            float(t_s),
            cars.copy(),  # the law's own
            self._haptic_seated[cars],
            s["v_cmd_mps"][cars],
            s["accelerator_target"][cars] * c.travel,
            np.where(external, self.ext[cars, 0] * c.travel, s["acc_angle_rad"][cars]),
            s["speed_mps"][cars],
            s["sensed_gap_m"][cars],
            self.haptic_memory[cars],
            c.k_acc,
            c.travel,
        )
        target_rad, stiffness, force = ask(
            self.haptic_law, self.haptic_target, readings, self._haptic_deadline
        )
        self.haptic_memory[cars] = readings.memory
        s["haptic_target"][cars] = target_rad / c.travel
        s["haptic_stiffness_n_per_rad"][cars] = stiffness
        s["haptic_force_n"][cars] = force
        self._haptic_seated[cars] = False

    def _advance_slots(self, t_s, gap_m, leader_speed_mps, failed, u, n_sub, start) -> bool:
        """The compiled kernel over every active slot; whether the noise needs a refill."""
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
        if self._advance is advance and plain:  # the first plain call: compiled ahead of time?
            self._advance = ahead_of_time(advance, *args) or advance
            self.kernel = "numba" if self._advance is advance else "ahead of time"
        refill = (self._advance if plain else advance)(*args)
        if self._advance is advance and plain:
            self._advance = entry_point(advance, *args)
        return bool(refill)

    def _ask_law(self, t_s, gap_m, leader_speed_mps, failed, u_mps) -> None:
        """The user's law's commands for every car whose controller runs, left in
        ``law_cmd_mps`` (the kernel's plugin law reads them); :class:`PluginError` for an
        answer that is not one finite, non-negative speed per car, an error or a hang."""
        if self._law_cars is None:
            self._law_cars = self._cars_of_law()
        cars, car = self._law_cars
        if car.size == 0:
            return
        cut = type(cars) is slice
        fail = failed[cars]
        readings = Readings(  # each reading the law's own copy (gathering copies already)
            float(t_s),
            car.copy(),
            _take(self._seated, cars, cut),
            np.where(fail, FAILED_SENSOR_GAP_M, gap_m[cars])
            if np.count_nonzero(fail)
            else _take(gap_m, cars, cut),
            _take(self._speed_mps, cars, cut),
            _take(leader_speed_mps, cars, cut),
            _take(u_mps, cars, cut),
            self.memory[cars],  # a view when cut: written in place
        )
        try:
            out = self._deadline.call(self.law.target_speeds, readings)
        except PluginError:
            raise
        except Exception as err:
            said = str(err).splitlines()[0] if str(err) else ""
            raise PluginError(
                f"controller.target {self.law_target!r}: target_speeds raised "
                f"{type(err).__name__} at t = {t_s:g} s: {said}"
            ) from None
        if not cut:
            self.memory[cars] = readings.memory  # the rows it wrote (gathered: a copy)
        self._law_cmd_mps[cars] = checked_speeds(self.law_target, out, car.size)
        if self._news:
            self._seated[cars], self._news = False, False


def _take(a: np.ndarray, cars: np.ndarray | slice, cut: bool) -> np.ndarray:
    """``a[cars]`` as a copy of its own (a slice's view is copied; gathering copies)."""
    return a[cars].copy() if cut else a[cars]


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


def sample_chain_args(scn) -> list[tuple[object, tuple]]:
    """Arguments of an open road's chain kernel (:func:`advance`) for ``scn``'s chain, from
    which :func:`hsc_cosim.aot.build` compiles it ahead of time (none for a chain whose
    haptic plugin law splits the sub-step into other kernels)."""
    chain = Chain(scn, 1)
    chain.activate(0, "external", haptic=True)
    captured: list[tuple] = []

    def capture(*args: object) -> bool:
        captured.append(args)
        return False

    chain._advance = capture  # the arguments _advance_slots passes, as it passes them
    chain.substep(0.0, np.array([10.0]), np.zeros(1))
    return [(advance, captured[0])] if captured else []  # none: a plugin's split sub-step


def warm_up(scn) -> None:
    """Compile (or load from numba's cache) the chain's kernel now.

    A paced live session calls this before its clock starts, so the first use of the
    kernel never makes its first sub-steps late. numba's kernel is compiled even when the
    chain runs ahead of time: numba is then imported and set up before the clock too (a
    ring's recording kernels are numba's; importing numba in the paced loop made it 0.5 s
    late).
    """
    chain = Chain(scn, 1)
    chain.activate(0, "external", haptic=True)
    chain.substep(0.0, np.array([10.0]), np.zeros(1))
    for kernel, args in sample_chain_args(scn):
        kernel(*args)  # numba's dispatcher, whatever the chain above used
