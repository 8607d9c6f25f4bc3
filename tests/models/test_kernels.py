"""The compiled kernels: ahead of time (``make install``) and numba give the same files to
the bit, a stale build is never used, and a session's process, ring or open road, imports
neither numba nor pandas, scipy or matplotlib (their start-up would cost more than SUMO's
whole session on a small network)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hsc_cosim.models import kernels
from hsc_cosim.session.ring import sample_ring_args
from hsc_cosim.session.ring_road import ring_step, sense_ring
from tests.conftest import RING_YAML, ROOT

pytestmark = pytest.mark.sumo

RUN = [
    "run",
    str(RING_YAML),
    "--duration",
    "120",
    "--set",
    "failure.time_s=60",
    "--set",
    "failure.observe_s=10",
    "--set",
    "failure.max_after_s=30",
]
MODULES = (
    "import sys; from hsc_cosim.cli import main; main({argv!r}); "
    "print(sorted(m for m in ('numba', 'pandas', 'scipy', 'matplotlib') if m in sys.modules))"
)
HIGHWAY = ["run", str(ROOT / "scenarios" / "highway.yaml"), "--duration", "120"]


def run(
    tmp_path, name: str, condition: str, jit: bool, command: list[str] = RUN
) -> tuple[dict, list[str]]:
    out = tmp_path / name
    env = os.environ | ({"HSC_COSIM_JIT": "1"} if jit else {})
    argv = [*command, "--condition", condition, "--out", str(out)]
    p = subprocess.run(
        [sys.executable, "-c", MODULES.format(argv=argv)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads((out / "run.json").read_text()), json.loads(
        p.stdout.strip().splitlines()[-1].replace("'", '"')
    )


@pytest.mark.parametrize("condition", ["haptic", "automated", "idm"])
def test_ahead_of_time_and_numba_write_the_same_files(tmp_path, condition):
    aot, modules = run(tmp_path, "aot", condition, jit=False)
    jit, _ = run(tmp_path, "jit", condition, jit=True)
    assert aot["kernel"] == "ahead of time", "make install compiles the ring's kernels"
    assert jit["kernel"] == "numba"
    assert modules == [], f"a ring session imported {modules}"
    assert aot["ended_by"] == jit["ended_by"]
    for name in ("trajectories.parquet", "ego.parquet", "metrics.json"):
        assert aot["files"][name]["sha256"] == jit["files"][name]["sha256"], name


def test_an_open_roads_chain_is_compiled_ahead_of_time_to_the_bit(tmp_path):
    aot, modules = run(tmp_path, "aot", "haptic", jit=False, command=HIGHWAY)
    jit, _ = run(tmp_path, "jit", "haptic", jit=True, command=HIGHWAY)
    assert aot["kernel"] == "ahead of time", "make install compiles the open road's chain"
    assert jit["kernel"] == "numba"
    assert modules == [], f"an open road's session imported {modules}"
    assert aot["equipped_teleported"] == jit["equipped_teleported"]
    for name in ("trajectories.parquet", "metrics.json"):
        assert aot["files"][name]["sha256"] == jit["files"][name]["sha256"], name


def test_a_build_for_other_sources_or_types_is_never_used(monkeypatch, tmp_path):
    ((kernel, args),) = [(k, a) for k, a in sample_ring_args() if k is sense_ring]
    assert kernels.ahead_of_time(kernel, *args) is not None  # built by make install
    wrong = list(args)
    wrong[4] = wrong[4].astype(np.float32)  # ring0_m of another dtype
    assert kernels.ahead_of_time(kernel, *wrong) is None
    monkeypatch.setattr(kernels, "source_digest", lambda: "0" * 16)
    kernels._aot_build.cache_clear()
    try:
        assert kernels.ahead_of_time(kernel, *args) is None
        assert kernels.ahead_of_time(ring_step, *sample_ring_args()[1][1]) is None
    finally:
        kernels._aot_build.cache_clear()


def test_the_type_key_tells_what_numba_would_tell():
    a = np.zeros((2, 3))
    assert kernels.type_key(a) != kernels.type_key(a.T)  # layout
    assert kernels.type_key(a) != kernels.type_key(a[0])  # dimensions
    assert kernels.type_key((1, 2.0)) != kernels.type_key((1.0, 2.0))
    assert kernels.type_key(True) != kernels.type_key(1)


def test_a_live_drives_warm_up_sets_numba_up_before_the_clock():
    """The chain runs ahead of time, but a live ring drive records with numba's kernels:
    the warm-up imports numba and compiles the chain's numba kernel before the paced loop
    (importing it inside the loop made a drive 0.5 s late)."""
    code = (
        "import sys; from hsc_cosim.models.chain import warm_up; "
        "from hsc_cosim.scenario.schema import RingScenario; warm_up(RingScenario()); "
        "from hsc_cosim.models.chain import advance; "
        "print('numba' in sys.modules, len(advance.dispatcher.overloads))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "1"]
