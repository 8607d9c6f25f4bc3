"""Live loop latency and pacing drift over a paced session (default 60 s).

Starts ``hsc-cosim pedal-emulator`` in a separate process sending at 100 Hz, runs a live
``haptic`` session against it in this process, and prints from its ``run.json``:

- latency: from taking a sub-step's pedal input to sending its command, p50 and p99
  (target p99 < 2 ms);
- pacing: lateness of every sub-step start against its absolute deadline, late
  sub-steps, and the drift (slope of lateness over time, target < 5 ms per minute).

Run: ``.venv/bin/python benchmarks/live_latency.py [--duration 60]``.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from hsc_cosim.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    emulator = subprocess.Popen(
        [sys.executable, "-m", "hsc_cosim.cli", "pedal-emulator", "--target", f"127.0.0.1:{port}",
         "--duration", str(a.duration + 30), "--every", "1000000000"],
        stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "live"
            rc = cli(["live", str(ROOT / "scenarios" / "ring.yaml"), "--condition", "haptic",
                      "--listen", f"127.0.0.1:{port}", "--duration", str(a.duration),
                      "--out", str(out)])  # fmt: skip
            if rc:
                raise SystemExit(rc)
            live = json.loads((out / "run.json").read_text())["live"]
    finally:
        emulator.terminate()
    p = live["pacing"]
    print(f"live haptic session, {a.duration:g} s paced, {p['substeps']} sub-steps of 0.02 s")
    print(f"latency  p50 {1e3 * live['latency_p50_s']:.3f} ms   p99 "
          f"{1e3 * live['latency_p99_s']:.3f} ms   (target p99 < 2 ms)")  # fmt: skip
    print(
        f"lateness p50 {1e3 * p['lateness_p50_s']:.3f} ms   p99 {1e3 * p['lateness_p99_s']:.3f}"
        f" ms   max {1e3 * p['lateness_max_s']:.3f} ms; late sub-steps {p['late_substeps']}"
    )
    print(f"drift {1e3 * p['drift_s_per_min']:.4f} ms per minute   (target < 5 ms/min)")
    print(
        f"datagrams accepted {live['link']['accepted']}, commands sent "
        f"{live['link']['commands_sent']}, pedal timeouts {live['pedal_timeouts']['count']}"
    )


if __name__ == "__main__":
    main()
