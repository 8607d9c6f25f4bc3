"""A pedal bridge emulator: plays a pedal profile over the live protocol.

``hsc-cosim pedal-emulator [--target 127.0.0.1:5005] [--profile drive]`` sends pedal
datagrams (:mod:`hsc_cosim.lab.wire`) at ``--rate`` Hz to a running ``hsc-cosim live`` or
``experiment`` and prints the commands it receives. Profiles:

- ``drive``: a synthetic driver cycle: accelerator around 0.2 with a slow oscillation
  and a brake press of 1.5 s every 25 s;
- ``lab``: a participant for rehearsing an experiment in every condition: the pedals
  rest while the commands say the automation drives (automated, before an
  intervention), the brake is pressed 1.5 s after a command reports the silent failure
  (0.5 for 3 s), and otherwise the ``drive`` cycle plays;
- ``constant:A[,B]``: accelerator ``A`` and brake ``B`` held;
- ``trace:FILE``: a recorded CSV ``t_s, accelerator, brake`` (as ``--pedal-trace``).

``--pause START:LENGTH`` stops sending for a while (to see the co-simulation's timeout).
Only the target's commands are read (valid ones: :func:`hsc_cosim.lab.wire.parse_command`)
and only one sender's scenes; anything else that reaches the emulator's port is counted
as dropped, never fatal.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hsc_cosim.lab.wire import DatagramError, Peer, encode_pedal, parse_command, parse_scene
from hsc_cosim.models.pedal_sources import TracePedals

Profile = Callable[[float], tuple[float, float]]


def drive_profile(t_s: float) -> tuple[float, float]:
    """Accelerator 0.2 +- 0.08 (40 s period); brake 0.3 for 1.5 s every 25 s."""
    if t_s % 25.0 > 23.5:
        return 0.0, 0.3
    return 0.2 + 0.08 * math.sin(2.0 * math.pi * t_s / 40.0), 0.0


class LabProfile:
    """The ``lab`` profile: what the commands say decides the pedals.

    Rest before the first command of a drive (none for ``idle_s``: between drives) and
    while ``automation`` is true; ``reaction_s`` after the first command with
    ``failure`` true, the brake at ``brake`` for ``press_s``; otherwise
    :func:`drive_profile`.
    """

    idle_s = 0.05  # 2.5 commands missed (a drive sends one every 0.02 s): between drives

    def __init__(self, reaction_s: float = 1.5, brake: float = 0.5, press_s: float = 3.0):
        self.reaction_s, self.brake, self.press_s = reaction_s, brake, press_s
        self.automation: bool | None = None
        self.failure_s = math.inf
        self.t_sim_s = -math.inf
        self.heard_s = -math.inf

    def observe(self, command: dict, t_s: float) -> None:
        """Take one command, received at emulator time ``t_s``; a simulated time that
        goes back is a new drive (an experiment's next step): the failure is forgotten."""
        if command["t_sim_s"] < self.t_sim_s:
            self.failure_s = math.inf
        self.t_sim_s, self.heard_s = command["t_sim_s"], t_s
        self.automation = bool(command.get("automation"))
        if command.get("failure") and not math.isfinite(self.failure_s):
            self.failure_s = t_s

    def __call__(self, t_s: float) -> tuple[float, float]:
        if t_s - self.heard_s > self.idle_s:  # no drive, or one whose commands are to come
            return 0.0, 0.0
        press = self.failure_s + self.reaction_s
        if press <= t_s < press + self.press_s:
            return 0.0, self.brake
        if self.automation and t_s < press:
            return 0.0, 0.0
        return drive_profile(t_s)


def make_profile(spec: str) -> Profile:
    """A profile from its command-line spelling; ``ValueError`` with one line if bad."""
    name, _, arg = spec.partition(":")
    if name == "drive" and not arg:
        return drive_profile
    if name == "lab" and not arg:
        return LabProfile()
    if name == "constant":
        try:
            values = [float(x) for x in arg.split(",")]
        except ValueError:
            values = []
        if not 1 <= len(values) <= 2:
            raise ValueError(f"profile {spec!r}: constant:A[,B] needs one or two numbers")
        acc, brk = [*values, 0.0][:2]
        if not (0 <= acc <= 1 and 0 <= brk <= 1):
            raise ValueError(f"profile {spec!r}: positions must lie in [0, 1]")
        return lambda _t: (acc, brk)
    if name == "trace" and arg:
        trace = TracePedals.from_csv(arg)
        return lambda t: trace.read(t)
    raise ValueError(f"profile {spec!r}: expected drive, lab, constant:A[,B] or trace:FILE")


@dataclass
class EmulatorStats:
    sent: int = 0
    received: int = 0
    scenes: int = 0
    dropped: int = 0
    last_command: dict = field(default_factory=dict)


def run_emulator(
    target: tuple[str, int],
    profile: Profile,
    rate_hz: float = 100.0,
    duration_s: float = 60.0,
    pause: tuple[float, float] | None = None,
    on_command: Callable[[dict], None] | None = None,
    stop: Callable[[], bool] | None = None,
    on_scene: Callable[[dict], None] | None = None,
    bind: tuple[str, int] = ("127.0.0.1", 0),
) -> EmulatorStats:
    """Send pedal datagrams for ``duration_s`` (paced to deadlines) and read the commands
    (and the scene stream, when ``hsc-cosim live --scene peer`` sends it here).

    ``target`` is an address (a resolved host). Commands are taken from ``target`` only,
    scenes from one sender; the rest is counted in ``dropped``. A profile with an
    ``observe(command, t_s)`` method sees every command (:class:`LabProfile`). ``bind``
    is the emulator's own address (its source port).
    """
    stats = EmulatorStats()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(bind)
    sock.setblocking(False)
    observe = getattr(profile, "observe", None)
    scenes = Peer()
    dt = 1.0 / rate_hz
    t0 = time.perf_counter()

    def take(data: bytes, addr: tuple) -> None:
        """One datagram: the target's command, one sender's scene, or dropped."""
        if addr == target:
            try:
                cmd = parse_command(data)
            except DatagramError:
                cmd = None
            if cmd is not None:
                stats.received += 1
                stats.last_command = cmd
                if observe is not None:
                    observe(cmd, time.perf_counter() - t0)
                if on_command is not None:
                    on_command(cmd)
                return
        scene = parse_scene(data)
        if scene is None or scenes.refuse(addr, scene["seq"]) is not None:
            stats.dropped += 1
            return
        scenes.accept(addr, scene["seq"])
        stats.scenes += 1
        if on_scene is not None:
            on_scene(scene)

    try:
        for n in range(round(duration_s * rate_hz)):
            if stop is not None and stop():
                break
            t = n * dt
            paused = pause is not None and pause[0] <= t < pause[0] + pause[1]
            if not paused:
                acc, brk = profile(t)
                try:
                    sock.sendto(encode_pedal(n, t, acc, brk), target)
                    stats.sent += 1
                except OSError:
                    pass
            _read_waiting(sock, take)
            delay = t0 + (n + 1) * dt - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    finally:
        sock.close()
    return stats


def _read_waiting(sock: socket.socket, take: Callable[[bytes, tuple], None]) -> None:
    """Hand ``take`` each datagram waiting in ``sock`` with its sender, 256 at most
    (bounded: a flood never stops the sending)."""
    for _ in range(256):
        try:
            data, addr = sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:  # nothing listening yet
            break
        take(data, tuple(addr[:2]))
