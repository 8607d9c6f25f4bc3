"""Live pedals: a real pedal in the loop over UDP, paced to wall-clock time.

The wire protocols (pedal datagrams, commands, the scene stream) are
:mod:`hsc_cosim.lab.wire`'s. Bad input never stops a session: a datagram that is not UTF-8
JSON, not an object, too long, or has a field out of its type is dropped as
``malformed`` (``seq`` must be an integer in ``[0, 2**63)``; the positions, ``t_s`` and
the forces must be numbers a float holds finitely); one whose ``v`` is not the integer 1
is dropped as ``version``; a pedal position outside ``[0, 1]`` is clipped. Datagrams are
accepted from one peer (:class:`hsc_cosim.lab.wire.Peer`: the configured one, or the first
that sends a valid datagram; others: ``foreign_peer``). A valid datagram whose ``seq``
is not above the last accepted one (a replay, a duplicate or a reordered datagram) is
dropped as ``stale``, so an old position never overrides a newer one. All of it is
counted per drive (:class:`LinkStats`, ``run.json`` ``live.link``) and logged at a
limited rate: the first of a kind at once, then at most one line per kind every
``DROP_LOG_INTERVAL_S`` with the number seen since. Datagrams the kernel drops because
the socket's receive buffer is full are never seen, so they cannot be counted.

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
they arrive, at most ``MAX_DATAGRAMS_PER_POLL`` per read, so a flood delays a sub-step by
one bounded read at most and the pedal timeout still acts. A sub-step that starts more
than ``late_tolerance_s`` after its deadline is counted late.
"""

from __future__ import annotations

import json
import logging
import math
import select
import socket
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from hsc_cosim.lab.wire import (
    MAX_DATAGRAM_BYTES,
    PROTOCOL_VERSION,
    DatagramError,
    PedalDatagram,
    Peer,
    encode_command,
    encode_scene,
    is_number,
    parse_pedal,
)
from hsc_cosim.storage.rundir import PEDAL_LOSS_LIMIT_S

# The wait reads again as long as time remains, so the bound only caps the work done past
# a deadline: the costliest 1024-byte JSON takes ~40 us to parse, 16 of them < 1 ms, half
# the 2 ms late tolerance. A bridge at 100 Hz to 1 kHz sends 2 to 20 datagrams per 0.02 s
# sub-step, read one by one as they arrive, so the bound never holds back a real peer.
MAX_DATAGRAMS_PER_POLL = 16
DROP_LOG_INTERVAL_S = 1.0  # at most one log line per kind of dropped datagram per interval
log = logging.getLogger("hsc_cosim.lab.live")


@dataclass
class LinkStats:
    """Counters of the pedal link (written to ``run.json``).

    ``received`` counts the datagrams read from the socket (not those the kernel dropped
    on a full receive buffer: they are never seen); ``stale`` the valid ones from the
    peer whose ``seq`` was not above the last accepted one.
    """

    received: int = 0
    accepted: int = 0
    malformed: int = 0
    version: int = 0
    clipped: int = 0
    foreign_peer: int = 0
    stale: int = 0
    commands_sent: int = 0


class _RateLimitedLog:
    """Warnings per kind: the first at once, then one per ``DROP_LOG_INTERVAL_S`` at most.

    Warnings due within the interval are only counted; the count goes with the next
    warning of the kind, or is logged by :meth:`flush` once the interval has passed.
    """

    def __init__(self) -> None:
        self.last_s: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    def warn(self, kind: str, msg: str, *args: object) -> None:
        """``log.warning(msg, *args)`` if the interval of ``kind`` has passed, else count it."""
        now = time.perf_counter()
        if now - self.last_s.get(kind, -math.inf) < DROP_LOG_INTERVAL_S:
            self.suppressed[kind] = self.suppressed.get(kind, 0) + 1
            return
        self.last_s[kind] = now
        more = self.suppressed.pop(kind, 0)
        if more:
            log.warning(msg + " (%d more %s since the last warning)", *args, more, kind)
        else:
            log.warning(msg, *args)

    def flush(self) -> None:
        """Log the counts of the kinds whose interval has passed."""
        if not self.suppressed:
            return
        now = time.perf_counter()
        for kind in [k for k in self.suppressed if now - self.last_s[k] >= DROP_LOG_INTERVAL_S]:
            more = self.suppressed.pop(kind)
            self.last_s[kind] = now
            log.warning("%d more %s datagrams since the last warning", more, kind)


class UdpPedalLink:
    """The UDP socket to one pedal bridge: receive pedal datagrams, send commands.

    Binds ``listen`` (127.0.0.1 unless ``allow_remote``); accepts datagrams from ``peer``
    if given, else from the first sender of a valid datagram, and only with a ``seq``
    above the last accepted one. Each :meth:`poll` reads at most
    ``MAX_DATAGRAMS_PER_POLL`` datagrams; drops are counted in ``stats`` and logged at a
    limited rate (:class:`_RateLimitedLog`).
    """

    def __init__(
        self,
        listen: tuple[str, int],
        allow_remote: bool = False,
        peer: tuple[str, int] | None = None,
    ) -> None:
        host = listen[0]
        if not allow_remote and host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"listening on {host} needs --allow-remote (default is 127.0.0.1)")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(listen)
        self.address = self.sock.getsockname()
        if peer is not None:  # datagrams arrive from an address, never from a name
            try:
                peer = (socket.gethostbyname(peer[0]), peer[1])
            except OSError:
                self.sock.close()
                raise ValueError(f"--peer {peer[0]}: unknown host") from None
        self.sender = Peer(peer)
        self.latest: PedalDatagram | None = None
        self.last_rx_wall_s = -math.inf
        self.stats = LinkStats()
        self._log = _RateLimitedLog()

    @property
    def peer(self) -> tuple | None:
        """The pedal bridge's address (None until it has sent a valid datagram)."""
        return self.sender.address

    def reset(self) -> None:
        """A new drive: counters from zero, no reading yet, and a peer that is not
        configured learnt again (the bridge may have restarted from another port)."""
        self.sender.reset()
        self.latest, self.last_rx_wall_s = None, -math.inf
        self.stats = LinkStats()
        self._drain()

    def _drain(self) -> None:
        """Discard what waits in the socket (datagrams from before the reset)."""
        while True:
            try:
                self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except BlockingIOError:
                return
            except OSError:
                continue

    def poll(self) -> None:
        """Read up to ``MAX_DATAGRAMS_PER_POLL`` waiting datagrams; never raises for one.

        Keeps the newest valid datagram from the peer in ``latest``; a datagram whose
        parsing fails in any way is counted ``malformed``.
        """
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except BlockingIOError:
                break
            except OSError:  # e.g. ICMP port unreachable from an earlier send
                continue
            self.stats.received += 1
            self._take(data, addr)
        self._log.flush()

    def _count(self, kind: str, msg: str, *args: object) -> None:
        """Count a datagram under ``kind`` (a :class:`LinkStats` field) and warn, rate-limited."""
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        self._log.warn(kind, msg, *args)

    def _take(self, data: bytes, addr: tuple) -> None:
        """Count one datagram; keep it in ``latest`` if it is valid, new and the peer's."""
        if self.sender.refuse(addr) is not None:
            self._count("foreign_peer", "datagram dropped: from %s:%d, not the peer", *addr[:2])
            return
        try:
            inp = parse_pedal(data)
        except DatagramError as err:
            self._count(err.kind, "datagram dropped: %s", err)
            return
        except Exception as err:  # a bug in parsing must not end the session
            self._count("malformed", "datagram dropped: %s: %s", type(err).__name__, err)
            return
        if self.sender.refuse(addr, inp.seq) is not None:
            msg = "datagram dropped: seq %d, not after the accepted %d"
            self._count("stale", msg, inp.seq, self.sender.seq)
            return
        if self.sender.accept(addr, inp.seq):
            log.info("pedal peer is %s:%d", *addr[:2])
        self.stats.accepted += 1
        if inp.clipped:
            self._count("clipped", "pedal position out of [0, 1] clipped (seq %d)", inp.seq)
        self.latest = inp
        self.last_rx_wall_s = time.perf_counter()

    def wait_until(self, deadline_s: float, spin_s: float = 0.0005) -> None:
        """Sleep until the ``perf_counter`` deadline, reading datagrams as they arrive.

        Returns once the deadline has passed, after one bounded :meth:`poll` at most.
        """
        while True:
            remaining = deadline_s - time.perf_counter()
            if remaining <= 0.0:
                self.poll()
                return
            if remaining > spin_s and select.select([self.sock], [], [], remaining - spin_s)[0]:
                self.poll()
                if time.perf_counter() >= deadline_s:
                    return  # that read ran into the deadline: it was the last one

    def send(self, payload: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(payload, self.peer)
            self.stats.commands_sent += 1
        except OSError as err:  # the bridge went away: keep simulating, the timeout acts
            log.debug("command not sent: %s", err)

    def close(self) -> None:
        self.sock.close()


def axis_fraction(raw: float, invert: bool = False, deadzone: float = 0.02) -> float:
    """A game-pedal axis (-1 released .. +1 pressed, or reversed) as a pedal fraction."""
    frac = ((-raw if invert else raw) + 1.0) / 2.0
    return 0.0 if frac < deadzone else min(frac, 1.0)


class JoystickInput:
    """Game pedals through SDL (pygame, the optional ``joystick`` extra).

    The same interface as :class:`UdpPedalLink` for :class:`LivePedals`, without haptic
    output: game pedals have no actuator, so the commands are not sent anywhere.
    """

    def __init__(
        self,
        accelerator_axis: int = 0,
        brake_axis: int = 1,
        invert: bool = False,
        device: int = 0,
    ) -> None:
        try:
            import pygame
        except ImportError:
            raise ValueError(
                "--pedal joystick needs pygame: pip install 'hsc-cosim[joystick]'"
            ) from None
        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() <= device:
            raise ValueError(f"no game controller {device} found")
        self._pg = pygame
        self.js = pygame.joystick.Joystick(device)
        if max(accelerator_axis, brake_axis) >= self.js.get_numaxes():
            raise ValueError(f"the controller has {self.js.get_numaxes()} axes")
        self.axes, self.invert = (accelerator_axis, brake_axis), invert
        self.address, self.peer = ("joystick", device), None
        self._seq = 0
        self.reset()

    def reset(self) -> None:
        """A new drive: counters from zero, no reading yet."""
        self.latest: PedalDatagram | None = None
        self.last_rx_wall_s = -math.inf
        self.stats = LinkStats()

    def wait_until(self, deadline_s: float, spin_s: float = 0.0005) -> None:
        remaining = deadline_s - time.perf_counter()
        if remaining > spin_s:
            time.sleep(remaining - spin_s)
        while time.perf_counter() < deadline_s:
            pass
        self._pg.event.pump()
        acc, brk = (axis_fraction(self.js.get_axis(a), self.invert) for a in self.axes)
        self._seq += 1
        self.latest = PedalDatagram(self._seq, time.perf_counter(), acc, brk)
        self.last_rx_wall_s = time.perf_counter()
        self.stats.received += 1
        self.stats.accepted += 1

    def send(self, payload: bytes) -> None:
        """No haptic output on game pedals."""

    def close(self) -> None:
        self._pg.quit()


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
    live position and the controller's target, and it is sent back (the pedal's
    mechanics run on the hardware). Without a valid datagram for ``timeout_s`` the ego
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


@dataclass(frozen=True)
class PedalCalibration:
    """Rest and full-travel readings of each pedal (``hsc-cosim pedal-check``).

    A live reading ``r`` becomes ``(r - rest) / (full - rest)``, clipped to [0, 1]: game
    pedals rest above 0 or never reach 1, and some read backwards (full below rest).
    """

    accelerator_rest: float = 0.0
    accelerator_full: float = 1.0
    brake_rest: float = 0.0
    brake_full: float = 1.0

    def __post_init__(self) -> None:
        for name in ("accelerator", "brake"):
            rest, full = getattr(self, f"{name}_rest"), getattr(self, f"{name}_full")
            if not (0.0 <= rest <= 1.0 and 0.0 <= full <= 1.0) or abs(full - rest) < 0.05:
                raise ValueError(
                    f"{name}: rest {rest:g} and full {full:g} must lie in [0, 1] "
                    "(the readings are fractions) at least 0.05 apart"
                )

    def apply(self, accelerator: float, brake: float) -> tuple[float, float]:
        def one(r: float, rest: float, full: float) -> float:
            return min(max((r - rest) / (full - rest), 0.0), 1.0)

        return (
            one(accelerator, self.accelerator_rest, self.accelerator_full),
            one(brake, self.brake_rest, self.brake_full),
        )

    @classmethod
    def load(cls, path) -> PedalCalibration:
        """Read a calibration file; ``ValueError`` (one line) if it is not one."""
        from pathlib import Path

        keys = [f.name for f in fields(cls)]
        try:
            if Path(path).is_dir() or Path(path).stat().st_size > 65536:
                raise ValueError("a directory or larger than 64 KiB")
            obj = json.loads(Path(path).read_text(encoding="utf-8"))
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
            missing = [k for k in keys if k not in obj]
            if missing:
                raise ValueError(f"no {missing[0]}")
            bad = [k for k in keys if not is_number(obj[k])]
            if bad:
                raise ValueError(f"{bad[0]} is {str(obj[bad[0]])[:20]!r}, not a finite number")
            return cls(**{k: float(obj[k]) for k in keys})
        except (OSError, ValueError, RecursionError) as err:
            reason = getattr(err, "strerror", None) or str(err).splitlines()[0]
            raise ValueError(f"{path}: not a pedal calibration ({reason})") from None

    def save(self, path, source: str) -> None:
        from pathlib import Path

        from hsc_cosim.storage.atomic import write_json

        write_json({"version": 1, "source": source, **asdict(self)}, Path(path))


def wait_for_pedal(link, wait_s: float) -> bool:
    """Wait up to ``wait_s`` for the first valid pedal reading; whether one came."""
    give_up = time.perf_counter() + wait_s
    while link.latest is None and time.perf_counter() < give_up:
        link.wait_until(min(time.perf_counter() + 0.05, give_up))
    return link.latest is not None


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
    source = Supervised(live) if condition == "automated" else live
    session = LiveSession(link, pacer, scene)
    hooks = SessionHooks(session.on_substep, stop, session.info, gui, session.attach)
    return run_session(scn, condition, out, fmt, source, hooks, force, overrides)
