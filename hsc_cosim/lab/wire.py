"""The wire protocols of a live session: pedal datagrams, commands, the scene stream.

One module for the three programs on the wire: the live session
(:mod:`hsc_cosim.lab.live`), the pedal bridge emulator (:mod:`hsc_cosim.lab.pedal_emulator`)
and the driver's view (:mod:`hsc_cosim.lab.view`). Version 1: JSON, one object per UDP
datagram (UTF-8).

- **Pedal datagram**, bridge to session (at most :data:`MAX_DATAGRAM_BYTES`): ``{"v": 1,
  "seq": n, "t_s": sender time, "accelerator": 0..1, "brake": 0..1}``, optionally
  ``"accelerator_force_n"`` and ``"brake_force_n"``.
- **Command**, session to bridge after every co-simulation sub-step: ``{"v": 1, "seq": n,
  "t_sim_s", "accelerator_stiffness", "accelerator_target", "speed_mps", "gap_m",
  "v_cmd_mps", "failure", "automation"}``: the stiffness ``K_hc`` of eq. 4 in N/rad and
  the target as a pedal fraction (null where not defined), whether the silent failure
  has happened, and whether the automation drives (automated condition, before the
  driver intervenes). With a plugin haptic law (``haptic.kind: plugin``) the stiffness
  and target are the law's, and ``"accelerator_feedback_force_n"`` is the force it adds
  at the foot plate in N (positive pushes the foot back; absent with the paper's law,
  which adds none).
- **Scene**, session to a renderer (at most :data:`MAX_SCENE_BYTES`, one Ethernet
  frame): ``{"v": 1, "type": "scene", "seq": n, "t_sim_s", "ego": id, "road":
  {"radius_m"}, "vehicles": [[id, x_m, y_m, yaw_rad, speed_mps, length_m], ...]}``, the
  ego first, then the cars nearest it; commands carry no ``type``.

Every reader accepts datagrams from one sender (:class:`Peer`: the configured one, or
the first that sends a valid datagram) whose ``seq`` increases, so a stray or a second
sender on the same port never replaces the stream, and a replayed or reordered datagram
never overrides a newer one. A datagram that does not parse is dropped, never raised.
"""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PROTOCOL_VERSION = 1
MAX_DATAGRAM_BYTES = 1024
MAX_SCENE_BYTES = 1400  # one Ethernet frame's payload: a scene never fragments
MAX_SEQ = 2**63  # seq lies in [0, MAX_SEQ): the range of a signed 64-bit counter
COMMAND_FIELDS = (
    "accelerator_stiffness",
    "accelerator_target",
    "speed_mps",
    "gap_m",
    "v_cmd_mps",
    "accelerator_feedback_force_n",
)


class DatagramError(ValueError):
    """A datagram that is dropped; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class PedalDatagram:
    """One valid pedal datagram (positions clipped to [0, 1])."""

    seq: int
    t_s: float
    accelerator: float
    brake: float
    accelerator_force_n: float = math.nan
    brake_force_n: float = math.nan
    clipped: bool = False


def is_number(x: object) -> bool:
    """A JSON number (not a boolean) that a float holds finitely."""
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:  # an integer beyond the float range
        return False


def _number(obj: dict, key: str, required: bool = True) -> float:
    """Field ``key`` as a finite float (NaN if optional and absent); else ``malformed``."""
    value = obj.get(key)
    if value is None and not required:
        return math.nan
    if is_number(value):
        return float(value)
    raise DatagramError("malformed", f"field {key!r} is not a finite number")


def _object(data: bytes, limit: int) -> dict:
    """A datagram's JSON object with an integer ``v`` of 1 and a ``seq`` in range."""
    if len(data) > limit:
        raise DatagramError("malformed", f"{len(data)} bytes, more than {limit}")
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):  # RecursionError: "[" * 1024
        raise DatagramError("malformed", "not UTF-8 JSON") from None
    if not isinstance(obj, dict):
        raise DatagramError("malformed", "not a JSON object")
    v = obj.get("v")
    if type(v) is not int or v != PROTOCOL_VERSION:  # not bool: True == 1
        raise DatagramError("version", f"protocol version {v!r:.20}, expected 1")
    seq = obj.get("seq")
    if type(seq) is not int or not 0 <= seq < MAX_SEQ:
        raise DatagramError("malformed", "field 'seq' is not an integer in [0, 2**63)")
    return obj


def parse_pedal(data: bytes) -> PedalDatagram:
    """Decode a pedal datagram, raising :class:`DatagramError` for one to drop.

    ``v`` must be the integer 1 (else ``version``); ``seq`` an integer in ``[0, 2**63)``
    and the numeric fields finite in a float (else ``malformed``).
    """
    obj = _object(data, MAX_DATAGRAM_BYTES)
    acc, brk = _number(obj, "accelerator"), _number(obj, "brake")
    acc_c, brk_c = min(max(acc, 0.0), 1.0), min(max(brk, 0.0), 1.0)
    return PedalDatagram(
        obj["seq"],
        _number(obj, "t_s"),
        acc_c,
        brk_c,
        _number(obj, "accelerator_force_n", required=False),
        _number(obj, "brake_force_n", required=False),
        clipped=(acc_c, brk_c) != (acc, brk),
    )


def encode_pedal(seq: int, t_s: float, accelerator: float, brake: float) -> bytes:
    """A pedal datagram (what a pedal bridge sends)."""
    msg = {
        "v": PROTOCOL_VERSION,
        "seq": seq,
        "t_s": round(t_s, 6),
        "accelerator": accelerator,
        "brake": brake,
    }
    return json.dumps(msg, separators=(",", ":")).encode()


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
    automation: bool = False,
    accelerator_feedback_force_n: float | None = None,
) -> bytes:
    """The command datagram sent back to the pedal bridge (NaN becomes null); the added
    force only when a plugin haptic law gives one (None: the field is left out)."""
    msg = {
        "v": PROTOCOL_VERSION,
        "seq": seq,
        "t_sim_s": round(t_sim_s, 6),
        "accelerator_stiffness": _json_value(accelerator_stiffness),
        "accelerator_target": _json_value(accelerator_target),
        "speed_mps": _json_value(speed_mps),
        "gap_m": _json_value(gap_m),
        "v_cmd_mps": _json_value(v_cmd_mps),
        "failure": bool(failure),
        "automation": bool(automation),
    }
    if accelerator_feedback_force_n is not None:
        msg["accelerator_feedback_force_n"] = _json_value(accelerator_feedback_force_n)
    return json.dumps(msg, separators=(",", ":")).encode()


def parse_command(data: bytes) -> dict:
    """A command datagram's content (the numeric fields numbers or null, the flags
    booleans); :class:`DatagramError` for one to drop, a scene among them."""
    obj = _object(data, 65536)
    if "type" in obj:
        raise DatagramError("malformed", "not a command")
    if not is_number(obj.get("t_sim_s")):
        raise DatagramError("malformed", "field 't_sim_s' is not a finite number")
    for key in COMMAND_FIELDS:
        if obj.get(key) is not None and not is_number(obj[key]):
            raise DatagramError("malformed", f"field {key!r} is not a number or null")
    for key in ("failure", "automation"):
        if not isinstance(obj.get(key, False), bool):
            raise DatagramError("malformed", f"field {key!r} is not a boolean")
    return obj


def encode_scene(
    seq: int, t_sim_s: float, ids: Sequence[str], poses: np.ndarray, radius_m: float
) -> bytes:
    """A scene datagram of ``poses`` (rows ``x, y, yaw, speed, length``, the ego first and
    the others nearest first) on a ring of ``radius_m`` centred on the origin, cut to
    :data:`MAX_SCENE_BYTES` from the far end."""
    rows = [[vid, *(round(float(x), 3) for x in p)] for vid, p in zip(ids, poses, strict=True)]
    head = {
        "v": PROTOCOL_VERSION,
        "type": "scene",
        "seq": seq,
        "t_sim_s": round(t_sim_s, 4),
        "ego": ids[0] if ids else None,
        "road": {"radius_m": round(radius_m, 3)},
    }
    n = len(rows)
    while True:
        data = json.dumps({**head, "vehicles": rows[:n]}, separators=(",", ":")).encode()
        if len(data) <= MAX_SCENE_BYTES or n <= 1:
            return data
        n -= 1


def parse_scene(data: bytes) -> dict | None:
    """A scene datagram's content, or None if it is not a valid one: at least the ego's
    row, every number finite, the road's radius (if any) a positive number."""
    try:
        obj = _object(data, 65536)
    except DatagramError:
        return None
    if obj.get("type") != "scene" or not is_number(obj.get("t_sim_s", 0.0)):
        return None
    rows, road = obj.get("vehicles"), obj.get("road", {})
    if (
        not isinstance(rows, list)
        or not rows
        or not all(
            isinstance(r, list)
            and len(r) == 6
            and isinstance(r[0], str)
            and all(map(is_number, r[1:]))
            for r in rows
        )
    ):
        return None
    if not isinstance(road, dict) or (
        "radius_m" in road and not (is_number(road["radius_m"]) and road["radius_m"] > 0)
    ):
        return None
    return obj


class Peer:
    """The one sender a reader accepts, and the last ``seq`` accepted from it.

    ``fixed`` (an address) is the only sender heard; without it the first sender of a
    valid datagram becomes the peer. :meth:`reset` forgets a learnt peer and its
    ``seq`` (a new drive: the bridge may have restarted, from another port, at seq 0).
    """

    def __init__(self, fixed: tuple[str, int] | None = None) -> None:
        self.fixed = fixed
        self.address: tuple | None = fixed
        self.seq = -1

    def reset(self) -> None:
        self.address, self.seq = self.fixed, -1

    def refuse(self, addr: tuple, seq: int | None = None) -> str | None:
        """Why a datagram from ``addr`` with ``seq`` is dropped (``foreign_peer``,
        ``stale``), or None to take it (then :meth:`accept`)."""
        if self.address is not None and tuple(addr[:2]) != tuple(self.address[:2]):
            return "foreign_peer"
        if seq is not None and seq <= self.seq:
            return "stale"
        return None

    def accept(self, addr: tuple, seq: int) -> bool:
        """Take a datagram; whether its sender just became the peer."""
        new = self.address is None
        self.address, self.seq = tuple(addr[:2]), seq
        return new


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> ``(host, port)``; ``ValueError`` with one line otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is not HOST:PORT")
    return host, int(port)


def resolve_address(text: str, flag: str) -> tuple[str, int]:
    """``HOST:PORT`` with the host looked up (datagrams arrive from an address, never a
    name); ``ValueError`` naming ``flag`` for a bad or unknown one."""
    try:
        host, port = parse_address(text)
        return socket.gethostbyname(host), port
    except ValueError as err:
        raise ValueError(f"{flag}: {err}") from None
    except (OSError, UnicodeError):
        raise ValueError(f"{flag} {text}: unknown host") from None
