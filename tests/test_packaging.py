"""The wheel a user installs carries the same code as the checkout: its
:func:`hsc_cosim.source_digest` equals the editable install's (the digest keys ``run.json``
and the ahead-of-time build, so a difference would mix or refuse results of one code)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import ROOT

PROBE = (
    "import hsc_cosim, hsc_cosim.analysis, hsc_cosim.sumo_net\n"
    "print(hsc_cosim.source_digest())\n"
    "print(hsc_cosim.__file__)\n"
    "print(hsc_cosim.analysis.__file__)\n"
    "print(hsc_cosim.sumo_net.__file__)\n"
)


def probe(cwd: Path, pythonpath: Path | None = None) -> list[str]:
    """The digest and where each top-level package was imported from, in a fresh process."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    proc = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_a_wheel_install_has_the_editable_installs_digest(tmp_path):
    src = tmp_path / "src"  # a copy: building in the checkout would write build/ into it
    ignore = shutil.ignore_patterns("__pycache__", "_aot", "*.egg-info", "build")
    for name in ("hsc_cosim", "analysis", "sumo_net"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copyfile(ROOT / name, src / name)
    pip = [sys.executable, "-m", "pip", "--quiet"]
    wheels, site = tmp_path / "wheels", tmp_path / "site"
    subprocess.run([*pip, "wheel", "--no-deps", "--wheel-dir", str(wheels), str(src)], check=True)
    (wheel,) = wheels.glob("hsc_cosim-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True)
    installed = probe(tmp_path, pythonpath=site)
    assert all(Path(f).is_relative_to(site / "hsc_cosim") for f in installed[1:]), installed
    editable = probe(tmp_path)
    assert all(Path(f).is_relative_to(ROOT) for f in editable[1:]), editable
    assert installed[0] == editable[0]
