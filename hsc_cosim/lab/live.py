"""Live pedals: a real pedal in the loop over UDP, paced to wall-clock time.

The pedal devices and how they treat bad datagrams are :mod:`hsc_cosim.lab.pedal_link`'s,
the calibration :mod:`hsc_cosim.lab.pedal_calibration`'s, the wire protocols
:mod:`hsc_cosim.lab.wire`'s.

Without a pedal datagram for ``timeout_s`` (0.2 s) the ego goes to a safe state
(accelerator released, braking). A drive whose pedal is lost for more than
:data:`~hsc_cosim.storage.rundir.PEDAL_LOSS_LIMIT_S` in all ends at once as
``pedal_lost``: it is incomplete, so it is never analysed and an experiment drives it again.

Scene stream (opt-in, ``hsc-cosim live --scene HOST:PORT``): after every sub-step (at
most ``scene_hz`` a second) the ring (centred on the origin, counter-clockwise) and the
poses of the cars nearest the ego along the ring, ``x, y`` in SUMO's network
coordinates, ``yaw`` counter-clockwise from the x axis, each car's position
extrapolated from SUMO's last step to the sub-step's time.

Pacing: sub-step ``n`` of the session starts at ``wall0 + n dt`` (absolute deadlines, so
lateness never accumulates); the wait listens to the socket, so datagrams are read as
they arrive, at most ``pedal_link.MAX_DATAGRAMS_PER_POLL`` per read, so a flood delays a sub-step by
one bounded read at most and the pedal timeout still acts. A sub-step that starts more
than ``late_tolerance_s`` after its deadline is counted late.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from hsc_cosim.lab.pedal_calibration import PedalCalibration
from hsc_cosim.lab.pedal_link import UdpPedalLink, log
from hsc_cosim.lab.wire import PROTOCOL_VERSION, encode_command, encode_scene
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.storage.rundir import PEDAL_LOSS_LIMIT_S


@dataclass
class Pacer:
    """Absolute wall-clock deadlines for simulated times (``perf_counter`` seconds)."""

    late_tolerance_s: float = 0.002
    wall0_s: float = math.nan
    sim0_s: float = math.nan
    late: int = 0
    lateness_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)

    def deadline(self, t_sim_s: float) -> float:
        if math.isnan(self.wall0_s):
            self.wall0_s, self.sim0_s = time.perf_counter(), t_sim_s
        return self.wall0_s + (t_sim_s - self.sim0_s)

    def started(self, deadline_s: float) -> float:
        """Record when a sub-step started against its deadline; return the start time."""
        now = time.perf_counter()
        lateness = now - deadline_s
        if lateness > self.late_tolerance_s:
            self.late += 1
        self.lateness_s.append(lateness)
        self.wall_s.append(now - self.wall0_s)
        return now

    def summary(self) -> dict:
        """Late sub-steps and the drift: the slope of lateness over wall time, per minute."""
        lat = np.asarray(self.lateness_s)
        wall = np.asarray(self.wall_s)
        drift = float(np.polyfit(wall, lat, 1)[0] * 60.0) if lat.size > 2 else math.nan
        return {
            "substeps": int(lat.size),
            "late_substeps": self.late,
            "late_tolerance_s": self.late_tolerance_s,
            "lateness_p50_s": float(np.percentile(lat, 50)) if lat.size else math.nan,
            "lateness_p99_s": float(np.percentile(lat, 99)) if lat.size else math.nan,
            "lateness_max_s": float(lat.max()) if lat.size else math.nan,
            "drift_s_per_min": drift,
        }


class LivePedals:
    """Pedal positions from the live link, one read per paced sub-step (a ``PedalInput``).

    On a haptic pedal the chain computes the accelerator stiffness of eq. 4 from the
    live position and the controller's target (or a plugin haptic law its target,
    stiffness and added force), and it is sent back (the pedal's mechanics run on the
    hardware). Without a valid datagram for ``timeout_s`` the ego
    goes to a safe state: accelerator released, brake applied progressively at
    ``safe_brake_rate`` per second up to ``safe_brake_max``; each such timeout is
    counted, timed and logged. Once the pedal has been lost for more than
    ``loss_limit_s`` in all (each loss from the last datagram before it to the first
    after it), ``stop`` is requested with the reason ``pedal_lost``: the drive ends at
    once, incomplete.
    """

    kind = "live"

    def __init__(
        self,
        link: UdpPedalLink,
        pacer: Pacer,
        timeout_s: float = 0.2,
        safe_brake_rate: float = 0.5,
        safe_brake_max: float = 0.4,
        calibration: PedalCalibration | None = None,
        loss_limit_s: float = PEDAL_LOSS_LIMIT_S,
        stop=None,
    ) -> None:
        self.link, self.pacer = link, pacer
        self.calibration = calibration
        self.timeout_s, self.loss_limit_s, self.stop = timeout_s, loss_limit_s, stop
        self.safe_brake_rate, self.safe_brake_max = safe_brake_rate, safe_brake_max
        self.in_control = True
        self.in_timeout = False
        self.timeouts: list[dict] = []
        self.lost_before_s = 0.0  # the losses that have ended
        self.loss_since_s = math.nan  # the last datagram before the current loss
        self.lost = False
        self.taken_wall_s = math.nan
        self.accelerator = self.brake = 0.0
        self.accelerator_force_n = self.brake_force_n = math.nan
        self.driver_brake = 0.0

    def lost_s(self, now: float | None = None) -> float:
        """Time without pedal datagrams so far, in all (the current loss included)."""
        if not self.in_timeout:
            return self.lost_before_s
        now = time.perf_counter() if now is None else now
        return self.lost_before_s + now - self.loss_since_s

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        deadline = self.pacer.deadline(t_s)
        self.link.wait_until(deadline)
        now = self.taken_wall_s = self.pacer.started(deadline)
        inp = self.link.latest
        if inp is None or now - self.link.last_rx_wall_s > self.timeout_s:
            if not self.in_timeout:
                self.in_timeout = True
                self.loss_since_s = (
                    self.link.last_rx_wall_s if inp is not None else self.pacer.wall0_s
                )
                self.timeouts.append({"t_sim_s": t_s, "wall_s": now - self.pacer.wall0_s})
                msg = "t = %.2f s: no pedal datagram for %.0f ms: safe state"
                log.warning(msg + " (accelerator released, braking)", t_s, 1e3 * self.timeout_s)
            if not self.lost and self.lost_s(now) > self.loss_limit_s:
                self.lost = True
                log.error(
                    "t = %.2f s: PEDAL LOST for more than %g s: the drive ends, incomplete",
                    t_s,
                    self.loss_limit_s,
                )
                if self.stop is not None:
                    self.stop.request("pedal_lost")
            self.accelerator = 0.0
            self.brake = min(self.brake + self.safe_brake_rate * dt_s, self.safe_brake_max)
        else:
            if self.in_timeout:
                self.in_timeout = False
                event = self.timeouts[-1]
                event["end_t_sim_s"] = t_s
                event["lost_s"] = self.link.last_rx_wall_s - self.loss_since_s
                self.lost_before_s += event["lost_s"]
                log.warning(
                    "t = %.2f s: pedal datagrams again after %.2f s: driver in control",
                    t_s,
                    event["lost_s"],
                )
            self.accelerator, self.brake = inp.accelerator, inp.brake
            if self.calibration is not None:
                self.accelerator, self.brake = self.calibration.apply(inp.accelerator, inp.brake)
            self.accelerator_force_n, self.brake_force_n = (
                inp.accelerator_force_n,
                inp.brake_force_n,
            )
        self.driver_brake = self.brake if not self.in_timeout else 0.0
        return self.accelerator, self.brake

    def loss_record(self) -> dict:
        """``run.json``'s ``live.pedal_timeouts``: each loss and the time lost in all."""
        return {
            "count": len(self.timeouts),
            "events": self.timeouts,
            "lost_s": self.lost_s(),
            "limit_s": self.loss_limit_s,
            "lost": self.lost,
        }


class SceneStream:
    """The scene datagrams of a live set-up: one socket for all its drives, so they come
    from one address (a view accepts that sender only) with one increasing ``seq``.

    ``to`` is where they go (set per drive when it is the pedal's address).
    """

    def __init__(self, to: tuple[str, int] | None = None, hz: float = 50.0) -> None:
        self.to, self.dt_s = to, 1.0 / hz
        self.seq = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(("", 0))
        self.address = ("127.0.0.1", self.sock.getsockname()[1])

    def send(self, t_s: float, ids: Sequence[str], poses: np.ndarray, radius_m: float) -> int:
        """Send one scene; its size in bytes (0: not sent)."""
        if self.to is None:
            return 0
        data = encode_scene(self.seq, t_s, ids, poses, radius_m)
        try:
            self.sock.sendto(data, self.to)
        except OSError:  # a renderer that is gone never stops the session
            return 0
        self.seq += 1
        return len(data)

    def close(self) -> None:
        self.sock.close()


class LiveSession:
    """Sends the command after every sub-step and measures the loop latency.

    Latency: from taking the sub-step's pedal input (after its deadline) to sending its
    command. The input's age (its arrival to its use) is at most one sub-step by design.
    """

    def __init__(self, link: UdpPedalLink, pacer: Pacer, scene: SceneStream | None = None) -> None:
        self.link, self.pacer = link, pacer
        self.seq = 0
        self.latency_s: list[float] = []
        self.scene = scene
        self.scene_next_s, self.scene_sent, self.scene_bytes = -math.inf, 0, 0
        self.road = None

    def attach(self, road) -> None:
        """The session's road (its poses feed the scene stream)."""
        self.road = road

    def send_scene(self, car, t_s: float) -> None:
        """The scene at ``t_s``, if one is due (at most ``scene_hz`` a second)."""
        if self.scene is None or self.road is None or t_s < self.scene_next_s - 1e-9:
            return
        self.scene_next_s = t_s + self.scene.dt_s
        ids, poses = self.road.poses(t_s, car.speed_mps)
        size = self.scene.send(t_s, ids, poses, self.road.loop_m / (2.0 * math.pi))
        if size:
            self.scene_sent += 1
            self.scene_bytes = max(self.scene_bytes, size)

    def on_substep(self, car, t_s: float, gap_m: float) -> None:
        """Send the command of the sub-step just computed (``car``: a ``SingleCar``)."""
        target = car.accelerator_target if car.uses_controller else math.nan
        law = car.chain.haptic_law is not None  # a plugin's added force goes out too
        payload = encode_command(
            self.seq,
            t_s,
            car.accelerator_stiffness_n_per_rad,
            target,
            car.speed_mps,
            gap_m,
            car.v_cmd_mps,
            car.failed,
            automation=not car.pedal_input.in_control,
            accelerator_feedback_force_n=car.accelerator_feedback_force_n if law else None,
        )
        self.link.send(payload)
        self.seq += 1
        self.latency_s.append(time.perf_counter() - car.pedal_input.taken_wall_s)
        self.send_scene(car, t_s)

    def info(self, car) -> dict:
        lat = np.asarray(self.latency_s)
        pedals = car.pedal_input
        return {
            "protocol_version": PROTOCOL_VERSION,
            "listen": list(self.link.address[:2]),
            "peer": list(self.link.peer[:2]) if self.link.peer else None,
            "link": vars(self.link.stats),
            "latency_p50_s": float(np.percentile(lat, 50)) if lat.size else math.nan,
            "latency_p99_s": float(np.percentile(lat, 99)) if lat.size else math.nan,
            "pacing": self.pacer.summary(),
            "pedal_timeouts": pedals.loss_record(),
            "intervention_t_s": getattr(pedals, "intervened_s", math.nan),
            "scene": None
            if self.scene is None or self.scene.to is None
            else {
                "to": list(self.scene.to),
                "datagrams": self.scene_sent,
                "max_bytes": self.scene_bytes,
            },
            "calibration": None
            if getattr(pedals, "calibration", None) is None
            else asdict(pedals.calibration),
        }


def drive_live(
    scn,
    condition: str,
    out,
    link,
    timeout_s: float = 0.2,
    *,
    fmt: str = "parquet",
    force: bool = False,
    overrides: Sequence[str] = (),
    gui: bool = False,
    scene: SceneStream | None = None,
    calibration: PedalCalibration | None = None,
    stop=None,
):
    """One paced session on an open pedal link (``hsc-cosim live`` and ``experiment``).

    Automated sessions supervise the live pedals (a press takes over); ``scene``
    sends the scene stream. ``stop`` (:class:`hsc_cosim.session.engine.StopRequest`) ends the
    session after its current step: Ctrl-C, or a pedal lost (``pedal_lost``). Returns
    :class:`hsc_cosim.session.record.RunResult`.
    """
    from hsc_cosim.models.pedal_sources import Supervised
    from hsc_cosim.session.engine import SessionHooks, StopRequest
    from hsc_cosim.session.ring import run_session

    stop = stop if stop is not None else StopRequest()
    pacer = Pacer()
    live = LivePedals(link, pacer, timeout_s, calibration=calibration, stop=stop)
    source = Supervised(live) if CONDITIONS[condition].automated else live
    session = LiveSession(link, pacer, scene)
    hooks = SessionHooks(session.on_substep, stop, session.info, gui, session.attach)
    return run_session(
        scn,
        condition,
        out,
        fmt=fmt,
        pedal_input=source,
        hooks=hooks,
        force=force,
        overrides=overrides,
    )
