"""The driver's view: the road ahead of the ego, drawn from the scene stream.

A separate process (``hsc-cosim view``, started by ``hsc-cosim live --view window``)
reads the live session's scene datagrams (:mod:`hsc_cosim.lab.live`, version 1) and draws,
at its own frame rate, what the participant sees from the driver's seat: the ring's
lane ahead and the cars on it in perspective, each drawn to scale by its distance
(a pinhole camera: a car ``d`` metres ahead is ``f w / d`` pixels wide), and a
speedometer. Being another process, it never holds up the 50 Hz loop: the session
only sends one datagram per sub-step.

:func:`project` is the pure geometry (tested without a screen); :class:`DriverView`
draws with pygame (SDL), on a window or, with ``SDL_VIDEODRIVER=dummy``, off-screen.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hsc_cosim.lab.wire import Peer, parse_scene

CAR_WIDTH_M, CAR_HEIGHT_M = 1.8, 1.45
EYE_HEIGHT_M = 1.2
EYE_BEHIND_FRONT_M = 2.5  # the driver sits this far behind the ego's front bumper
LANE_WIDTH_M = 3.5
SKY, GROUND, ROAD, MARKING = (170, 200, 235), (96, 140, 80), (70, 70, 75), (235, 235, 235)
CAR_COLOUR, EGO_TEXT = (200, 40, 40), (250, 250, 250)
DIALS_KMH = (60, 120, 180, 240, 300)  # the ring runs below 30 km/h: the first dial
MIN_READS_PER_FRAME = 1024
"""Datagrams a frame reads at least before its time budget can end the reading: four
times what Linux's default receive buffer (208 KiB) holds of small datagrams (256), so
whatever was queued when a frame began is read before it is drawn, however slow the
machine."""


def dial_kmh(kmh: float, current: float = DIALS_KMH[0]) -> float:
    """The speedometer's full scale: the smallest dial at or above every speed shown so
    far (it never shrinks, so the needle's scale stays put)."""
    return float(next((d for d in DIALS_KMH if d >= max(kmh, current)), DIALS_KMH[-1]))


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at the driver's eye: ``width_px x height_px``, horizontal field
    of view ``fov_deg``."""

    width_px: int = 1280
    height_px: int = 720
    fov_deg: float = 70.0

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / math.tan(math.radians(self.fov_deg) / 2.0)


def eye(ego_pose: Sequence[float]) -> tuple[float, float, float]:
    """The driver's eye ``(x, y, yaw)`` from the ego's pose (front bumper, yaw)."""
    x, y, yaw = ego_pose[0], ego_pose[1], ego_pose[2]
    return (x - EYE_BEHIND_FRONT_M * math.cos(yaw), y - EYE_BEHIND_FRONT_M * math.sin(yaw), yaw)


def to_camera(eye_pose: tuple[float, float, float], x, y) -> tuple[np.ndarray, np.ndarray]:
    """World points -> ``(forward, left)`` metres in the driver's frame."""
    ex, ey, yaw = eye_pose
    dx, dy = np.asarray(x) - ex, np.asarray(y) - ey
    c, s = math.cos(yaw), math.sin(yaw)
    return dx * c + dy * s, -dx * s + dy * c


def project(
    poses: np.ndarray, cam: Camera, min_forward_m: float = 0.5
) -> list[tuple[int, float, float, float, float, float]]:
    """Screen rectangles of the cars ahead, far to near: ``(row, left, top, width, height,
    distance_m)``.

    ``poses``: rows ``x, y, yaw, speed, length`` (the scene's), the ego first. Each car
    is drawn as its rear face (front bumper minus its length along its yaw), ``f w / d``
    wide and ``f h / d`` high at forward distance ``d``, standing on the ground
    ``EYE_HEIGHT_M`` below the horizon; cars behind the eye are left out.
    """
    e = eye(poses[0])
    f = cam.focal_px
    out = []
    for i in range(1, len(poses)):
        x, y, yaw, _, length = poses[i]
        rx, ry = x - length * math.cos(yaw), y - length * math.sin(yaw)
        fwd, left = (float(v) for v in to_camera(e, rx, ry))
        if fwd < min_forward_m:
            continue
        w, h = f * CAR_WIDTH_M / fwd, f * CAR_HEIGHT_M / fwd
        cx = cam.width_px / 2.0 - f * left / fwd
        ground = cam.height_px / 2.0 + f * EYE_HEIGHT_M / fwd
        out.append((i, cx - w / 2.0, ground - h, w, h, fwd))
    return sorted(out, key=lambda r: -r[5])


def road_polygon(
    eye_pose: tuple[float, float, float],
    radius_m: float,
    cam: Camera,
    side_m: float,
    ahead_m: float = 150.0,
    n: int = 60,
) -> list[tuple[float, float]]:
    """Screen points of the ring's line ``side_m`` left of its centreline, from the eye
    ahead for ``ahead_m`` (the ring is centred on the origin, counter-clockwise)."""
    ex, ey, _ = eye_pose
    a0 = math.atan2(ey, ex)
    a = a0 + np.linspace(0.0, ahead_m / radius_m, n)
    r = radius_m - side_m
    fwd, left = to_camera(eye_pose, r * np.cos(a), r * np.sin(a))
    keep = fwd > 0.5
    f = cam.focal_px
    xs = cam.width_px / 2.0 - f * left[keep] / fwd[keep]
    ys = cam.height_px / 2.0 + f * EYE_HEIGHT_M / fwd[keep]
    return list(zip(xs.tolist(), ys.tolist(), strict=True))


class DriverView:
    """Draws scenes with pygame on a window (or off-screen with ``SDL_VIDEODRIVER=dummy``)."""

    def __init__(self, cam: Camera = Camera(), title: str = "hsc-cosim: driver's view") -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self.pg, self.cam = pygame, cam
        pygame.display.init()
        pygame.font.init()
        self.screen = pygame.display.set_mode((cam.width_px, cam.height_px))
        pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, max(18, cam.height_px // 14))
        self.small = pygame.font.Font(None, max(14, cam.height_px // 30))
        self.dial_kmh = DIALS_KMH[0]

    def draw(self, scene: dict | None) -> None:
        pg, cam, sc = self.pg, self.cam, self.screen
        w, h = cam.width_px, cam.height_px
        sc.fill(SKY)
        pg.draw.rect(sc, GROUND, (0, h // 2, w, h - h // 2))
        if scene is None:
            text = self.small.render("waiting for the session's scene ...", True, (20, 20, 20))
            sc.blit(text, (20, 20))
            pg.display.flip()
            return
        poses = np.array([r[1:] for r in scene["vehicles"]], dtype=float)
        radius = float(scene.get("road", {}).get("radius_m", 0.0)) or None
        e = eye(poses[0])
        if radius:
            left = road_polygon(e, radius, cam, LANE_WIDTH_M / 2.0)
            right = road_polygon(e, radius, cam, -LANE_WIDTH_M / 2.0)
            if len(left) > 2 and len(right) > 2:
                pg.draw.polygon(sc, ROAD, [*left, *reversed(right)])
                pg.draw.lines(sc, MARKING, False, left, 3)
                pg.draw.lines(sc, MARKING, False, right, 3)
        for _i, x, y, cw, ch, _d in project(poses, cam):
            if cw > 4 * w:  # nearer than the bonnet: nothing to draw
                continue
            pg.draw.rect(sc, CAR_COLOUR, (x, y, max(cw, 1.0), max(ch, 1.0)))
            pg.draw.rect(sc, (60, 10, 10), (x, y + 0.55 * ch, max(cw, 1.0), max(0.12 * ch, 1.0)))
        self._speedometer(float(poses[0][3]))
        pg.display.flip()

    def _speedometer(self, speed_mps: float) -> None:
        pg, cam, sc = self.pg, self.cam, self.screen
        r = cam.height_px // 7
        cx, cy = cam.width_px - r - 20, cam.height_px - r - 20
        pg.draw.circle(sc, (25, 25, 30), (cx, cy), r)
        pg.draw.circle(sc, (200, 200, 200), (cx, cy), r, 2)
        kmh = 3.6 * speed_mps
        self.dial_kmh = dial_kmh(kmh, self.dial_kmh)
        full = self.dial_kmh

        def at(value_kmh: float, frac: float) -> tuple[float, float]:
            a = math.radians(225 - 270 * min(max(value_kmh, 0.0), full) / full)
            return cx + frac * r * math.cos(a), cy - frac * r * math.sin(a)

        for tick in range(0, int(full) + 1, int(full) // 6):
            pg.draw.line(sc, (220, 220, 220), at(tick, 0.8), at(tick, 0.95), 2)
        pg.draw.line(sc, (255, 90, 40), (cx, cy), at(kmh, 0.85), 4)
        text = self.font.render(f"{kmh:4.0f} km/h", True, EGO_TEXT)
        sc.blit(text, (cx - text.get_width() // 2, cy + r // 3))

    def screenshot(self, path) -> None:
        self.pg.image.save(self.screen, str(path))

    def pump(self) -> bool:
        """Handle window events; False once the window is closed."""
        return not any(e.type == self.pg.QUIT for e in self.pg.event.get())

    def close(self) -> None:
        self.pg.display.quit()


class SceneReader:
    """The scene stream's socket, drained every frame: the newest scene of one sender.

    Only one sender's scenes are kept (:class:`hsc_cosim.lab.wire.Peer`: ``peer``, or the
    first sender of a valid scene), each newer than the last; another sender's datagram
    is dropped unread (no JSON parsed), so a flood costs a ``recvfrom`` a datagram.
    """

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None = None) -> None:
        self.sock, self.sender = sock, Peer(peer)
        self.scene: dict | None = None
        self.scenes = self.dropped = 0

    def drain(self, deadline_s: float) -> bool:
        """Read the socket until it is empty, or, once :data:`MIN_READS_PER_FRAME` were
        read, until ``deadline_s`` (``time.perf_counter``) has passed; whether it is
        empty (False: a flood goes on beyond the frame's time)."""
        sock, reads = self.sock, 0
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except BlockingIOError:
                return True
            except OSError:  # an ICMP error of an earlier send: not a datagram
                continue
            reads += 1
            if self.sender.refuse(addr) is not None:
                self.dropped += 1
            else:
                got = parse_scene(data)
                if got is None or self.sender.refuse(addr, got["seq"]) is not None:
                    self.dropped += 1
                else:
                    self.sender.accept(addr, got["seq"])
                    self.scene, self.scenes = got, self.scenes + 1
            if reads >= MIN_READS_PER_FRAME and time.perf_counter() >= deadline_s:
                return False

    def wait(self, until_s: float) -> None:
        """Until ``until_s`` (``time.perf_counter``), read whatever arrives."""
        import select

        while (left := until_s - time.perf_counter()) > 0:
            if select.select([self.sock], [], [], left)[0]:
                self.drain(until_s)


def run_view(
    listen: tuple[str, int],
    cam: Camera = Camera(),
    fps: float = 60.0,
    duration_s: float | None = None,
    screenshot: str | None = None,
    peer: tuple[str, int] | None = None,
    parent_pid: int | None = None,
) -> dict:
    """Draw the scenes arriving on ``listen`` at ``fps`` until the window closes, SIGTERM
    (the live session ends), ``duration_s``, or the process ``parent_pid`` ends; return
    the frames drawn, the scenes received and dropped, the frames drawn ``behind`` (a
    flood still queued beyond the frame's time), the ``seq`` of the last scene drawn and
    the frame rate.

    Between frames the view reads its socket as datagrams come (:class:`SceneReader`);
    before each frame it reads all that is queued (at least :data:`MIN_READS_PER_FRAME`
    datagrams, then until the frame is due), so every frame draws the newest scene of
    the session that had arrived when it began, a flood costs frames nothing and never
    delays the end.
    """
    import signal

    ended: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, _: ended.append(signum))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(listen)
    sock.setblocking(False)
    view = DriverView(cam)
    reader = SceneReader(sock, peer)
    frames = behind = 0
    last_seq = None
    t0 = time.perf_counter()
    period = 1.0 / fps
    try:
        while view.pump() and not ended:
            due = t0 + frames * period
            reader.wait(due)
            if duration_s is not None and time.perf_counter() - t0 >= duration_s:
                break
            if parent_pid is not None and os.getppid() != parent_pid:
                break  # the live session is gone (even kill -9): so is its view
            if not reader.drain(due):
                behind += 1
            view.draw(reader.scene)
            frames += 1
            last_seq = None if reader.scene is None else reader.scene["seq"]
        if screenshot:
            view.screenshot(screenshot)
    finally:
        view.close()
        sock.close()
    wall = time.perf_counter() - t0
    return {
        "frames": frames,
        "scenes": reader.scenes,
        "dropped": reader.dropped,
        "behind": behind,
        "last_seq": last_seq,
        "fps": frames / wall if wall > 0 else 0.0,
    }
