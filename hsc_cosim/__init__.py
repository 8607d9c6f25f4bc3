"""hsc-cosim: SUMO co-simulation of haptic shared control against phantom traffic jams."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

__version__ = "0.2.0"
_PACKAGES = ("hsc_cosim", "hsc_cosim.analysis", "hsc_cosim.sumo_net")
"""The installed packages (``analysis`` and ``sumo_net`` sit beside ``hsc_cosim`` in a
checkout and inside it in a wheel)."""


def package_modules() -> dict[str, Path]:
    """Every module of the installed package: its file by dotted name (``__init__``
    named as such), wherever the package is installed."""
    found = {}
    for package in _PACKAGES:
        spec = importlib.util.find_spec(package)
        base = Path(next(iter(spec.submodule_search_locations))).resolve()  # type: ignore[union-attr]
        for path in sorted(base.rglob("*.py")):
            parts = path.relative_to(base).with_suffix("").parts
            if ".".join((package, *parts[:1])) in _PACKAGES[1:]:  # a package of its own
                continue
            found[".".join((package, *parts))] = path
    return found


@functools.cache
def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of every module of the installed package
    (:func:`package_modules`).

    Each module by its dotted name and bytes, wherever the package is installed (a
    checkout's editable install and a wheel give the same digest for the same code).
    Recorded in every ``run.json`` and study manifest, so results of different code are
    never mixed, even between releases of the same version number; the key of the
    ahead-of-time build.
    """
    h = hashlib.sha256()
    for name, path in package_modules().items():
        h.update(name.encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]
