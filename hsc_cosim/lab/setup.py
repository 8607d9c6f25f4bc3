"""What a live drive needs around the session: the pedal link, its calibration, the
driver's view and the scene stream, set up once for every drive of a command (one
socket, so the view hears one sender) and closed with it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from hsc_cosim.lab.live import SceneStream, drive_live
from hsc_cosim.lab.pedal_calibration import PedalCalibration
from hsc_cosim.lab.pedal_link import JoystickInput, UdpPedalLink, wait_for_pedal
from hsc_cosim.lab.wire import parse_address, resolve_address
from hsc_cosim.scenario.conditions import FAILURE_CONDITIONS
from hsc_cosim.session.engine import StopRequest

VIEWS = ("none", "window", "sumo-gui")


class LabError(ValueError):
    """A pedal, view or scene option that cannot be used (one line)."""


class NoPedal(RuntimeError):
    """No pedal reading came within the wait before a drive."""


@dataclass(frozen=True, kw_only=True)
class PedalOptions:
    """The pedal: ``udp`` datagrams on ``listen`` (only from ``peer`` if given; a
    non-loopback address needs ``allow_remote``) or a ``joystick``'s ``axes``
    (accelerator, brake). A drive ends as ``pedal_lost`` after ``timeout_s`` without
    a reading too often; ``wait_s`` is the wait for the first reading."""

    pedal: str = "udp"
    listen: str = "127.0.0.1:5005"
    allow_remote: bool = False
    peer: str | None = None
    timeout_s: float = 0.2
    wait_s: float = 30.0
    axes: str = "0,1"
    invert_axes: bool = False
    calibration: Path | None = None


@dataclass(frozen=True, kw_only=True)
class ViewOptions:
    """The driver's view (:data:`VIEWS`) and where the scene stream goes (``HOST:PORT``,
    ``peer``: to the pedal's address), ``scene_hz`` datagrams a second."""

    view: str = "none"
    scene: str | None = None
    scene_hz: float = 50.0


def open_link(opts: PedalOptions) -> UdpPedalLink | JoystickInput:
    """The pedal link of ``opts`` (UDP socket or joystick); :class:`LabError` if not."""
    if not (0 < opts.timeout_s <= 10) or not (0 < opts.wait_s <= 3600):
        raise LabError("--timeout must lie in (0, 10] s and --wait in (0, 3600] s")
    if opts.pedal == "udp":
        peer = parse_address(opts.peer) if opts.peer else None
        try:
            return UdpPedalLink(parse_address(opts.listen), opts.allow_remote, peer)
        except OSError as err:
            raise LabError(f"--listen {opts.listen}: {err.strerror or err}") from None
    axes = opts.axes.split(",")
    if opts.pedal != "joystick" or len(axes) != 2 or not all(a.strip().isdigit() for a in axes):
        raise LabError("--pedal udp or joystick, and --axes two axis numbers, e.g. 0,1")
    return JoystickInput(int(axes[0]), int(axes[1]), opts.invert_axes)


def has_display() -> bool:
    """Whether a window can open (sumo-gui without one kills the process)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@contextlib.contextmanager
def stopping() -> Iterator[StopRequest]:
    """While a live session drives: Ctrl-C and SIGTERM end it after the current step
    (everything recorded is written), instead of interrupting the command."""
    stop = StopRequest()
    signals = (signal.SIGINT, signal.SIGTERM)
    before = {sig: signal.signal(sig, lambda *_: stop.request()) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def failure_warning(scn, conditions: tuple[str, ...]) -> str | None:
    """What to warn of when drives that should meet the silent failure end before it
    (or it is switched off); None when they meet it."""
    failing = [c for c in conditions if c in FAILURE_CONDITIONS]
    if failing and scn.failure.enabled and not scn.failure_in(failing[0]):
        return (
            f"the drives last {scn.duration_s:g} s and the silent failure is at "
            f"{scn.failure.time_s:g} s: no {'/'.join(failing)} drive will meet it"
        )
    if scn.failure.enabled is False and failing:
        return "failure.enabled is false: no drive meets the silent failure"
    return None


def _say(text: str) -> None:
    print(text, flush=True)


class LiveSetup:
    """The link, the calibration, the view and the scene stream of every drive of one
    command; ``say`` prints what the participant's operator is told."""

    def __init__(
        self, pedal: PedalOptions, view: ViewOptions, say: Callable[[str], None] = _say
    ) -> None:
        if view.view not in VIEWS:
            raise LabError(f"--view: one of {', '.join(VIEWS)}, not {view.view!r}")
        if view.view != "none" and not has_display():
            raise LabError(f"--view {view.view} needs a display (DISPLAY is not set)")
        if not 1 <= view.scene_hz <= 1000:
            raise LabError("--scene-hz: must lie in [1, 1000]")
        self.view, self.say = view.view, say
        self.calibration = None
        if pedal.calibration is not None:
            try:
                self.calibration = PedalCalibration.load(pedal.calibration)
            except ValueError as err:
                raise LabError(f"--calibration: {err}") from None
        self.timeout_s, self.wait_s = pedal.timeout_s, pedal.wait_s
        peer = view.scene in (None, "peer")
        to = None if peer else resolve_address(view.scene, "--scene")
        self.scene_to_peer = view.scene == "peer"
        self.link = open_link(pedal)  # before the view: a refused link leaves no process
        self.scene = None
        if view.scene is not None or self.view == "window":
            self.scene = SceneStream(to, view.scene_hz)
        self.viewer = self._start_view() if self.view == "window" else None

    def _start_view(self) -> subprocess.Popen:
        """``hsc-cosim view`` in its own process, drawing this set-up's scene stream."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        src = self.scene.address
        view = ["view", "--listen", f"127.0.0.1:{port}", "--peer", f"{src[0]}:{src[1]}"]
        viewer = subprocess.Popen(
            [sys.executable, "-m", "hsc_cosim.cli", *view, "--parent-pid", str(os.getpid())]
        )
        self.scene.to = ("127.0.0.1", port)
        return viewer

    def wait_pedal(self) -> None:
        """A new drive's pedal: the link's counters from zero and the peer learnt again,
        then wait for a reading (:class:`NoPedal` if none comes within the wait)."""
        self.link.reset()
        a = self.link.address
        self.say(f"waiting for the pedal on {a[0]}:{a[1]} ...")
        if not wait_for_pedal(self.link, self.wait_s):
            raise NoPedal(f"no pedal datagram within {self.wait_s:g} s")

    def drive(self, scn, condition: str, out: Path, what: str, **run_args):
        """One live session (:func:`hsc_cosim.lab.live.drive_live`) with this set-up's
        pedal, view, scene stream and calibration, started once the pedal is there;
        Ctrl-C or SIGTERM ends it with everything written, as a pedal lost too long does."""
        self.wait_pedal()
        if self.scene_to_peer:
            self.scene.to = self.link.peer
        self.say(f"driving {what} for {scn.duration_s:g} s; Ctrl-C ends the session")
        with stopping() as stop:
            return drive_live(
                scn,
                condition,
                out,
                self.link,
                self.timeout_s,
                gui=self.view == "sumo-gui",
                scene=self.scene,
                calibration=self.calibration,
                stop=stop,
                **run_args,
            )

    def close(self) -> None:
        self.link.close()
        if self.scene is not None:
            self.scene.close()
        if self.viewer is not None:  # the view says how many frames it drew, then ends
            self.viewer.terminate()
            try:
                self.viewer.wait(5.0)
            except subprocess.TimeoutExpired:
                self.viewer.kill()
