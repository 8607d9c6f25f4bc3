"""Live pedals: a real pedal in the loop over UDP, paced to wall-clock time.

Protocol, version 1: JSON, one object per datagram (UTF-8, at most 1024 bytes).

- in, from the pedal bridge: ``{"v": 1, "seq": n, "t_s": sender time, "accelerator":
  0..1, "brake": 0..1}``, optionally ``"accelerator_force_n"`` and ``"brake_force_n"``;
- out, to the sender's address after every co-simulation sub-step: ``{"v": 1, "seq": n,
  "t_sim_s", "accelerator_stiffness", "accelerator_target", "speed_mps", "gap_m",
  "v_cmd_mps", "failure"}``: the stiffness ``K_hc`` of eq. 4 in N/rad and the target as a
  pedal fraction (null where not defined), for the hardware's pedal mechanics.

Bad input never stops a session: a datagram that is not JSON, not an object, too long,
of another version or without a numeric field is dropped; a pedal position outside
``[0, 1]`` is clipped; all of it is counted and logged. Datagrams are accepted from one
peer: the configured one, or the first that sends a valid datagram.

Pacing: sub-step ``n`` of the session starts at ``wall0 + n dt`` (absolute deadlines, so
lateness never accumulates); the wait listens to the socket, so datagrams are read as
they arrive. A sub-step that starts more than ``late_tolerance_s`` after its deadline is
counted late.
"""

from __future__ import annotations

import json
import logging
import math
import select
import socket
import time
from dataclasses import dataclass, field

import numpy as np

PROTOCOL_VERSION = 1
MAX_DATAGRAM_BYTES = 1024
log = logging.getLogger("hsc_cosim.live")


class DatagramError(ValueError):
    """A datagram that is dropped; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class PedalInput:
    """One valid pedal datagram (positions clipped to [0, 1])."""

    seq: int
    t_s: float
    accelerator: float
    brake: float
    accelerator_force_n: float = math.nan
    brake_force_n: float = math.nan
    clipped: bool = False


def _number(obj: dict, key: str, required: bool = True) -> float:
    value = obj.get(key)
    if value is None and not required:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DatagramError("malformed", f"field {key!r} is not a finite number")
    return float(value)


def parse_pedal(data: bytes) -> PedalInput:
    """Decode a pedal datagram, raising :class:`DatagramError` for one to drop."""
    if len(data) > MAX_DATAGRAM_BYTES:
        raise DatagramError("malformed", f"{len(data)} bytes, more than {MAX_DATAGRAM_BYTES}")
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise DatagramError("malformed", "not UTF-8 JSON") from None
    if not isinstance(obj, dict):
        raise DatagramError("malformed", "not a JSON object")
    if obj.get("v") != PROTOCOL_VERSION:
        raise DatagramError("version", f"protocol version {obj.get('v')!r}, expected 1")
    seq = obj.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int):
        raise DatagramError("malformed", "field 'seq' is not an integer")
    acc, brk = _number(obj, "accelerator"), _number(obj, "brake")
    acc_c, brk_c = min(max(acc, 0.0), 1.0), min(max(brk, 0.0), 1.0)
    return PedalInput(
        seq,
        _number(obj, "t_s"),
        acc_c,
        brk_c,
        _number(obj, "accelerator_force_n", required=False),
        _number(obj, "brake_force_n", required=False),
        clipped=(acc_c, brk_c) != (acc, brk),
    )


def _json_value(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def encode_command(
    seq: int,
    t_sim_s: float,
    accelerator_stiffness: float,
    accelerator_target: float,
    speed_mps: float,
    gap_m: float,
    v_cmd_mps: float,
    failure: bool,
) -> bytes:
    """The command datagram sent back to the pedal bridge (NaN becomes null)."""
    return json.dumps(
        {
            "v": PROTOCOL_VERSION,
            "seq": seq,
            "t_sim_s": round(t_sim_s, 6),
            "accelerator_stiffness": _json_value(accelerator_stiffness),
            "accelerator_target": _json_value(accelerator_target),
            "speed_mps": _json_value(speed_mps),
            "gap_m": _json_value(gap_m),
            "v_cmd_mps": _json_value(v_cmd_mps),
            "failure": bool(failure),
        },
        separators=(",", ":"),
    ).encode()


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> ``(host, port)``; ``ValueError`` with one line otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is not HOST:PORT")
    return host, int(port)


@dataclass
class LinkStats:
    """Counters of the pedal link (written to ``run.json``)."""

    received: int = 0
    accepted: int = 0
    malformed: int = 0
    version: int = 0
    clipped: int = 0
    foreign_peer: int = 0
    commands_sent: int = 0


class UdpPedalLink:
    """The UDP socket to one pedal bridge: receive pedal datagrams, send commands.

    Binds ``listen`` (127.0.0.1 unless ``allow_remote``); accepts datagrams from ``peer``
    if given, else from the first sender of a valid datagram.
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
        self.peer = peer
        self.latest: PedalInput | None = None
        self.last_rx_wall_s = -math.inf
        self.stats = LinkStats()

    def poll(self) -> None:
        """Read every waiting datagram; keep the newest valid one from the peer."""
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from an earlier send
                continue
            self.stats.received += 1
            if self.peer is not None and addr != self.peer:
                self.stats.foreign_peer += 1
                log.warning("datagram from %s:%d dropped: not the peer", *addr[:2])
                continue
            try:
                inp = parse_pedal(data)
            except DatagramError as err:
                setattr(self.stats, err.kind, getattr(self.stats, err.kind) + 1)
                log.warning("datagram dropped: %s", err)
                continue
            if self.peer is None:
                self.peer = addr
                log.info("pedal peer is %s:%d", *addr[:2])
            self.stats.accepted += 1
            if inp.clipped:
                self.stats.clipped += 1
                log.warning("pedal position out of [0, 1] clipped (seq %d)", inp.seq)
            self.latest = inp
            self.last_rx_wall_s = time.perf_counter()

    def wait_until(self, deadline_s: float, spin_s: float = 0.0005) -> None:
        """Sleep until the ``perf_counter`` deadline, reading datagrams as they arrive."""
        while True:
            remaining = deadline_s - time.perf_counter()
            if remaining <= 0.0:
                self.poll()
                return
            if remaining > spin_s:
                readable, _, _ = select.select([self.sock], [], [], remaining - spin_s)
                if readable:
                    self.poll()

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
        self, accelerator_axis: int = 0, brake_axis: int = 1, invert: bool = False,
        device: int = 0,
    ) -> None:  # fmt: skip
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
        self.latest: PedalInput | None = None
        self.last_rx_wall_s = -math.inf
        self.stats = LinkStats()
        self._seq = 0

    def wait_until(self, deadline_s: float, spin_s: float = 0.0005) -> None:
        remaining = deadline_s - time.perf_counter()
        if remaining > spin_s:
            time.sleep(remaining - spin_s)
        while time.perf_counter() < deadline_s:
            pass
        self._pg.event.pump()
        acc, brk = (axis_fraction(self.js.get_axis(a), self.invert) for a in self.axes)
        self._seq += 1
        self.latest = PedalInput(self._seq, time.perf_counter(), acc, brk)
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
    counted, timed and logged.
    """

    def __init__(
        self,
        link: UdpPedalLink,
        pacer: Pacer,
        timeout_s: float = 0.2,
        safe_brake_rate: float = 0.5,
        safe_brake_max: float = 0.4,
    ) -> None:
        self.link, self.pacer = link, pacer
        self.timeout_s = timeout_s
        self.safe_brake_rate, self.safe_brake_max = safe_brake_rate, safe_brake_max
        self.in_control = True
        self.in_timeout = False
        self.timeouts: list[dict] = []
        self.taken_wall_s = math.nan
        self.accelerator = self.brake = 0.0
        self.accelerator_force_n = self.brake_force_n = math.nan
        self.driver_brake = 0.0

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        deadline = self.pacer.deadline(t_s)
        self.link.wait_until(deadline)
        now = self.taken_wall_s = self.pacer.started(deadline)
        inp = self.link.latest
        if inp is None or now - self.link.last_rx_wall_s > self.timeout_s:
            if not self.in_timeout:
                self.in_timeout = True
                self.timeouts.append({"t_sim_s": t_s, "wall_s": now - self.pacer.wall0_s})
                msg = "t = %.2f s: no pedal datagram for %.0f ms: safe state"
                log.warning(msg + " (accelerator released, braking)", t_s, 1e3 * self.timeout_s)
            self.accelerator = 0.0
            self.brake = min(self.brake + self.safe_brake_rate * dt_s, self.safe_brake_max)
        else:
            if self.in_timeout:
                self.in_timeout = False
                self.timeouts[-1]["end_t_sim_s"] = t_s
                log.warning("t = %.2f s: pedal datagrams again: driver in control", t_s)
            self.accelerator, self.brake = inp.accelerator, inp.brake
            self.accelerator_force_n, self.brake_force_n = (
                inp.accelerator_force_n,
                inp.brake_force_n,
            )
        self.driver_brake = self.brake if not self.in_timeout else 0.0
        return self.accelerator, self.brake


class LiveSupervision:
    """Full automation with a live driver who can intervene by pressing either pedal.

    Until the driver presses a pedal beyond ``threshold`` the automation drives
    (``in_control`` False); from then on the live pedals do (the automation
    disengages, as an ACC does).
    """

    def __init__(self, live: LivePedals, threshold: float = 0.05) -> None:
        self.live, self.threshold = live, threshold
        self.in_control = False
        self.intervened_s = math.nan
        self.accelerator_force_n = self.brake_force_n = math.nan
        self.driver_brake = 0.0

    @property
    def taken_wall_s(self) -> float:
        return self.live.taken_wall_s

    @property
    def timeouts(self) -> list[dict]:
        return self.live.timeouts

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        live = self.live
        human = live.read(t_s, dt_s)
        self.driver_brake = live.driver_brake
        self.accelerator_force_n, self.brake_force_n = live.accelerator_force_n, live.brake_force_n
        pressed = not live.in_timeout and max(human) > self.threshold
        if not self.in_control and pressed:
            self.in_control = True
            self.intervened_s = t_s
            log.warning("t = %.2f s: the driver intervenes: pedals are theirs", t_s)
        return human


class LiveSession:
    """Sends the command after every sub-step and measures the loop latency.

    Latency: from taking the sub-step's pedal input (after its deadline) to sending its
    command. The input's age (its arrival to its use) is at most one sub-step by design.
    """

    def __init__(self, link: UdpPedalLink, pacer: Pacer) -> None:
        self.link, self.pacer = link, pacer
        self.seq = 0
        self.latency_s: list[float] = []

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
        )
        self.link.send(payload)
        self.seq += 1
        self.latency_s.append(time.perf_counter() - car.pedal_input.taken_wall_s)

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
            "pedal_timeouts": {"count": len(pedals.timeouts), "events": pedals.timeouts},
            "intervention_t_s": getattr(pedals, "intervened_s", math.nan),
        }
