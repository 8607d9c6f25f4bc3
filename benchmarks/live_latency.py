"""Live loop latency and pacing drift over a paced session (default 60 s), without and
with the driver's view.

Starts ``hsc-cosim pedal-emulator`` in a separate process sending at 100 Hz, runs a live
``haptic`` session against it (``hsc-cosim live``, its own process), twice: alone, and
with ``--view window`` (the scene stream to ``hsc-cosim view`` drawing off-screen with
SDL's dummy driver: the same drawing, no display needed). Prints from each
``run.json``:

- latency: from taking a sub-step's pedal input to sending its command, p50 and p99
  (target p99 < 2 ms);
- pacing: lateness of every sub-step start against its absolute deadline, late
  sub-steps, and the drift (slope of lateness over time, target < 5 ms per minute);
- the view's frames per second (target >= 30) and the scene datagrams.

Run: ``.venv/bin/python benchmarks/live_latency.py [--duration 60]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def session(duration_s: float, view: bool) -> tuple[dict, str]:
    """One paced haptic session against an emulator process; with ``view`` the driver's
    view runs beside it (``--view window``, off-screen: SDL's dummy video driver)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "pedal-emulator",
            "--target",
            f"127.0.0.1:{port}",
            "--duration",
            str(duration_s + 30),
            "--every",
            "1000000000",
        ],
        stdout=subprocess.DEVNULL,
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    extra = []
    if view:
        env |= {"SDL_VIDEODRIVER": "dummy", "DISPLAY": os.environ.get("DISPLAY", ":bench")}
        extra = ["--view", "window"]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "live"
            r = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "hsc_cosim.cli",
                    "live",
                    str(ROOT / "scenarios/ring.yaml"),
                    "--condition",
                    "haptic",
                    "--listen",
                    f"127.0.0.1:{port}",
                    "--duration",
                    str(duration_s),
                    "--out",
                    str(out),
                    *extra,
                ],
                capture_output=True,
                text=True,
                env=env,
                check=False,
            )
            if r.returncode:
                raise SystemExit(r.stderr)
            live = json.loads((out / "run.json").read_text())["live"]
    finally:
        emulator.terminate()
    drawn = next((ln for ln in r.stdout.splitlines() if ln.startswith("view:")), "")
    return live, drawn


def report(name: str, live: dict) -> None:
    p = live["pacing"]
    print(f"{name}: {p['substeps']} sub-steps of 0.02 s")
    print(
        f"  latency  p50 {1e3 * live['latency_p50_s']:.3f} ms   p99 "
        f"{1e3 * live['latency_p99_s']:.3f} ms   (target p99 < 2 ms)"
    )
    print(
        f"  lateness p50 {1e3 * p['lateness_p50_s']:.3f} ms   p99 {1e3 * p['lateness_p99_s']:.3f}"
        f" ms   max {1e3 * p['lateness_max_s']:.3f} ms; late sub-steps {p['late_substeps']}"
    )
    print(f"  drift {1e3 * p['drift_s_per_min']:.4f} ms per minute   (target < 5 ms/min)")
    print(
        f"  datagrams accepted {live['link']['accepted']}, commands sent "
        f"{live['link']['commands_sent']}, pedal timeouts {live['pedal_timeouts']['count']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args()
    plain, _ = session(a.duration, view=False)
    viewed, drawn = session(a.duration, view=True)
    print(f"live haptic sessions, {a.duration:g} s paced each, one after the other")
    report("without the view", plain)
    report("with the driver's view and the scene stream", viewed)
    print(
        f"  {drawn} (target >= 30 fps); scene datagrams {viewed['scene']['datagrams']}, "
        f"largest {viewed['scene']['max_bytes']} bytes"
    )
    print(
        f"latency p99 with / without the view: "
        f"{viewed['latency_p99_s'] / plain['latency_p99_s']:.2f}"
    )


if __name__ == "__main__":
    main()
