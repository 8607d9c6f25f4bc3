"""Whether a study's analysis on disk is current: ``analysis.json``, written last.

The stamp holds one digest of everything the analysis read and wrote: the package's code
(:func:`hsc_cosim.source_digest`), the options it ran with, and every file of the study
directory but the stamp and the locks (its path and size, and the SHA-256 of every file
up to :data:`HASHED_BYTES`; larger files, the trajectories, by size and modification
time, their SHA-256 being in their ``run.json``). A study whose digest is the stamp's
has not changed since: ``hsc-cosim analyze`` says so and does nothing.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from hsc_cosim import source_digest
from hsc_cosim.storage.atomic import read_json, write_json

STAMP = "analysis.json"
HASHED_BYTES = 1 << 20
"""Files up to this size are hashed; larger ones are known by size and mtime."""
_SKIPPED = {STAMP, ".lock"}


def state_digest(study: Path, options: dict) -> str:
    """SHA-256 of the code, ``options`` and every file under ``study`` (see the module)."""
    h = hashlib.sha256(f"{source_digest()}\0{sorted(options.items())!r}\0".encode())
    root = Path(study)
    for top, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            path = Path(top, name)
            if name in _SKIPPED or path.is_symlink():
                continue
            st = path.stat()
            h.update(f"{path.relative_to(root)}\0{st.st_size}\0".encode())
            if st.st_size <= HASHED_BYTES:
                h.update(hashlib.sha256(path.read_bytes()).digest())
            else:
                h.update(str(st.st_mtime_ns).encode())
    return h.hexdigest()


def current(study: Path, options: dict) -> Path | None:
    """The report ``study``'s stamp names if the stamp is its digest now with the same
    ``options``; None otherwise (no stamp, a damaged one, any change)."""
    path = Path(study) / STAMP
    if not path.is_file():
        return None
    try:
        stamp = read_json(path)
        stored, report = stamp["digest"], Path(study) / str(stamp["report"])
    except (ValueError, KeyError, TypeError):
        return None  # a damaged stamp: analyse again
    return report if stored == state_digest(study, options) else None


def remove_stamp(study: Path) -> None:
    """Forget that the analysis was current (before any of it is rewritten)."""
    (Path(study) / STAMP).unlink(missing_ok=True)


def write_stamp(study: Path, options: dict, report: Path) -> None:
    """Record the study's digest once its analysis (``report``, inside it) is written."""
    stamp = {
        "digest": state_digest(study, options),
        "report": str(Path(report).relative_to(study)),
        "options": options,
    }
    write_json(stamp, Path(study) / STAMP)
