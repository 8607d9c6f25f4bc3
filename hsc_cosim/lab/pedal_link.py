"""The pedal devices of a live session: a pedal bridge over UDP, or game pedals (SDL).

Bad input never stops a session: a datagram that is not UTF-8 JSON, not an object, too
long, or has a field out of its type is dropped as ``malformed`` (``seq`` must be an
integer in ``[0, 2**63)``; the positions, ``t_s`` and the forces must be numbers a float
holds finitely); one whose ``v`` is not the integer 1 is dropped as ``version``; a pedal
position outside ``[0, 1]`` is clipped. Datagrams are accepted from one peer
(:class:`hsc_cosim.lab.wire.Peer`: the configured one, or the first that sends a valid
datagram; others: ``foreign_peer``). A valid datagram whose ``seq`` is not above the last
accepted one (a replay, a duplicate or a reordered datagram) is dropped as ``stale``, so
an old position never overrides a newer one. All of it is counted per drive
(:class:`LinkStats`, ``run.json`` ``live.link``) and logged at a limited rate: the first
of a kind at once, then at most one line per kind every ``DROP_LOG_INTERVAL_S`` with the
number seen since. Datagrams the kernel drops because the socket's receive buffer is full
are never seen, so they cannot be counted. The wire protocols are
:mod:`hsc_cosim.lab.wire`'s; the session that reads these devices, :mod:`hsc_cosim.lab.live`.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from dataclasses import dataclass

from hsc_cosim.lab.wire import MAX_DATAGRAM_BYTES, DatagramError, PedalDatagram, Peer, parse_pedal

# The wait reads again as long as time remains, so the bound only caps the work done past
# a deadline: the costliest 1024-byte JSON takes ~40 us to parse, 16 of them < 1 ms, half
# the 2 ms late tolerance. A bridge at 100 Hz to 1 kHz sends 2 to 20 datagrams per 0.02 s
# sub-step, read one by one as they arrive, so the bound never holds back a real peer.
MAX_DATAGRAMS_PER_POLL = 16
DROP_LOG_INTERVAL_S = 1.0  # at most one log line per kind of dropped datagram per interval
log = logging.getLogger("hsc_cosim.lab.live")  # the live session's messages, all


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

    The same interface as :class:`UdpPedalLink` for :class:`hsc_cosim.lab.live.LivePedals`,
    without haptic output: game pedals have no actuator, so the commands are not sent
    anywhere.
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


def wait_for_pedal(link, wait_s: float) -> bool:
    """Wait up to ``wait_s`` for the first valid pedal reading; whether one came."""
    give_up = time.perf_counter() + wait_s
    while link.latest is None and time.perf_counter() < give_up:
        link.wait_until(min(time.perf_counter() + 0.05, give_up))
    return link.latest is not None
