"""A pedal bridge emulator: plays a pedal profile over the live protocol.

``hsc-cosim pedal-emulator [--target 127.0.0.1:5005] [--profile drive]`` sends pedal
datagrams (protocol version 1, :mod:`hsc_cosim.live`) at ``--rate`` Hz to a running
``hsc-cosim live`` and prints the commands it receives. Profiles:

- ``drive``: a synthetic driver cycle: accelerator around 0.2 with a slow oscillation
  and a brake press of 1.5 s every 25 s;
- ``constant:A[,B]``: accelerator ``A`` and brake ``B`` held;
- ``trace:FILE``: a recorded CSV ``t_s, accelerator, brake`` (as ``--pedal-trace``).

``--pause START:LENGTH`` stops sending for a while (to see the co-simulation's timeout).
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hsc_cosim.live import PROTOCOL_VERSION
from hsc_cosim.pedal_sources import TracePedals

Profile = Callable[[float], tuple[float, float]]


def drive_profile(t_s: float) -> tuple[float, float]:
    """Accelerator 0.2 +- 0.08 (40 s period); brake 0.3 for 1.5 s every 25 s."""
    if t_s % 25.0 > 23.5:
        return 0.0, 0.3
    return 0.2 + 0.08 * math.sin(2.0 * math.pi * t_s / 40.0), 0.0


def make_profile(spec: str) -> Profile:
    """A profile from its command-line spelling; ``ValueError`` with one line if bad."""
    name, _, arg = spec.partition(":")
    if name == "drive" and not arg:
        return drive_profile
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
    raise ValueError(f"profile {spec!r}: expected drive, constant:A[,B] or trace:FILE")


@dataclass
class EmulatorStats:
    sent: int = 0
    received: int = 0
    scenes: int = 0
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
) -> EmulatorStats:
    """Send pedal datagrams for ``duration_s`` (paced to deadlines) and read the commands
    (and the scene stream, when ``hsc-cosim live --scene peer`` sends it here)."""
    stats = EmulatorStats()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    dt = 1.0 / rate_hz
    t0 = time.perf_counter()
    try:
        for n in range(round(duration_s * rate_hz)):
            if stop is not None and stop():
                break
            t = n * dt
            paused = pause is not None and pause[0] <= t < pause[0] + pause[1]
            if not paused:
                acc, brk = profile(t)
                msg = {"v": PROTOCOL_VERSION, "seq": n, "t_s": round(t, 6),
                       "accelerator": acc, "brake": brk}  # fmt: skip
                try:
                    sock.sendto(json.dumps(msg).encode(), target)
                    stats.sent += 1
                except OSError:
                    pass
            while True:
                try:
                    data = sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # nothing listening yet
                    break
                obj = json.loads(data)
                if isinstance(obj, dict) and obj.get("type") == "scene":
                    stats.scenes += 1
                    if on_scene is not None:
                        on_scene(obj)
                    continue
                stats.received += 1
                stats.last_command = obj
                if on_command is not None:
                    on_command(stats.last_command)
            delay = t0 + (n + 1) * dt - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    finally:
        sock.close()
    return stats
