"""A researcher's own SUMO scenario: its ``.sumocfg`` read as SUMO reads it, and checked.

:func:`read_sumocfg` lets SUMO itself read the configuration: ``sumo -c FILE
--save-configuration OUT`` writes every option the file sets under its full name (file
options absolute, relative to the file), or fails with SUMO's own reason (an unknown or
duplicated option, a value of the wrong type). So whatever SUMO accepts is read as SUMO
reads it (any root element, ``value`` or ``v`` attributes or the element's text,
synonyms such as ``n``, ``net``, ``r`` and ``routes``, options at any depth), and what it
refuses is refused with its reason, in one line (:class:`SumocfgError`). Before SUMO sees
it the file must be a regular file of at most :data:`MAX_SUMOCFG_BYTES` without external
entities or runaway entity expansion (SUMO's XML reader expands entities without a limit).
The route and additional files are read once, streamed
(:func:`hsc_cosim.scenario.sumo_files.scan`): their vehicle types, the files they include
and the outputs their detectors write. Options a co-simulation cannot honour are refused
(:data:`hsc_cosim.scenario.sumo_options.REFUSED_OPTIONS`).

:func:`hsc_cosim.sumo.staging.stage` writes the configuration SUMO runs into the run
directory. :func:`equipped` draws which vehicles carry the chain, per vehicle id, so that
the equipped sets of two shares are nested.
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from hsc_cosim.scenario.sumo_files import (
    INCLUDES,
    SumocfgError,
    check_root,
    included,
    scan,
    xml_parser,
)
from hsc_cosim.scenario.sumo_options import (
    FILE_OPTIONS,
    INPUT_OPTIONS,
    REFUSED_OPTIONS,
    is_true,
    read_path,
    split_files,
    sumo_time_s,
    unescaped,
)
from hsc_cosim.storage.atomic import sha256

MAX_SUMOCFG_BYTES = 1_000_000
"""The largest configuration read (SUMO's own are a few kB; a bigger one is refused
before anything parses it)."""


@dataclass(frozen=True)
class SumoConfig:
    """A ``.sumocfg`` as SUMO read it: its path, its options (SUMO's full name -> value,
    file options absolute) and each option's section, and its inputs."""

    path: Path
    options: dict[str, str]
    sections: dict[str, str] = field(default_factory=dict)
    inputs: dict[str, list[Path]] = field(default_factory=dict)
    """Each input option's files, absolute."""

    def number(self, name: str) -> float | None:
        """An option's value as a number: SUMO's times (``begin``, ``end``,
        ``step-length``: seconds, ``h:m:s`` or ``d:h:m:s``, to the millisecond), else a
        float; None when the file leaves it out."""
        value = self.options.get(name)
        if value is None:
            return None
        try:
            return sumo_time_s(value) if name in ("begin", "end", "step-length") else float(value)
        except ValueError:
            raise SumocfgError(
                f"{self.path}: {name}: {value!r} is not a time SUMO reads "
                f"(SUMO: Invalid Number Format (double) {value})"
            ) from None

    def input_files(self) -> list[Path]:
        """Every input file the options name, in option order."""
        return [p for files in self.inputs.values() for p in files]

    def xml_inputs(self) -> list[Path]:
        """The route and additional files (the XML files :func:`scan` reads)."""
        return self.inputs.get("route-files", []) + self.inputs.get("additional-files", [])


_NORMALISED: dict[tuple[str, str], list[tuple[str, str, str]]] = {}
"""SUMO's reading of a configuration, by path and content (one ``sumo`` process each)."""


def read_sumocfg(path: str | os.PathLike) -> SumoConfig:
    """Read and check ``path`` (see the module docstring); :class:`SumocfgError` if not."""
    path = Path(path)
    data = _read_bounded(path)
    _screen(data, path)
    path = path.resolve()
    rows = _sumo_options(path, data)
    options = {name: unescaped(value) if name in FILE_OPTIONS else value for _, name, value in rows}
    sections = {name: section for section, name, _ in rows}
    for name, why in REFUSED_OPTIONS.items():
        if name in options and (name != "mesosim" or is_true(options[name])):
            raise SumocfgError(f"{path}: {name}: cannot be honoured ({why})")
    if "net-file" not in options:
        raise SumocfgError(f"{path}: names no net-file")
    inputs = {}
    for name in INPUT_OPTIONS:
        if name in options and sections.get(name) != "gui_only":
            files = [read_path(f) for f in split_files(options[name])]
            for f in files:
                if not (f.is_dir() if name == "phemlight-path" else f.is_file()):
                    raise SumocfgError(f"{path}: {name}: {f} does not exist")
            inputs[name] = files
    cfg = SumoConfig(path, options, sections, inputs)
    for f in cfg.inputs["net-file"]:
        check_root(f)
    for f in cfg.xml_inputs():
        for inc in included(f):
            for _, attr, target in scan(inc).inputs:
                if not target.absolute().exists():
                    raise SumocfgError(f"{inc}: {attr}: {target} does not exist")
    return cfg


def _read_bounded(path: Path) -> bytes:
    """The bytes of the configuration ``path``: a regular file (a FIFO or a device may never
    end) of at most :data:`MAX_SUMOCFG_BYTES`."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SumocfgError(f"{path}: no such SUMO configuration file") from None
    except OSError as err:
        raise SumocfgError(f"{path}: cannot read ({err.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SumocfgError(f"{path}: not a regular file (a SUMO configuration is a file)")
    if st.st_size > MAX_SUMOCFG_BYTES:
        raise SumocfgError(
            f"{path}: larger than {MAX_SUMOCFG_BYTES} bytes ({st.st_size}); a "
            "SUMO configuration is a few kB"
        )
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_SUMOCFG_BYTES + 1)
    except OSError as err:
        raise SumocfgError(f"{path}: cannot read ({err.strerror})") from None
    if len(data) > MAX_SUMOCFG_BYTES:
        raise SumocfgError(f"{path}: larger than {MAX_SUMOCFG_BYTES} bytes")
    return data


def _screen(data: bytes, path: Path) -> None:
    """Refuse external entities and runaway entity expansion (expat's amplification limit)
    before SUMO's XML reader, which has no limit, sees the file; anything else malformed
    is left to SUMO, whose reason is reported."""
    if b"<!" not in data:  # no DOCTYPE, no entity: nothing to screen
        return
    parser = xml_parser(path)
    try:
        parser.Parse(data, True)
    except expat.ExpatError as err:
        if err.code == expat.errors.codes.get(expat.errors.XML_ERROR_AMPLIFICATION_LIMIT_BREACH):
            raise SumocfgError(
                f"{path}: its entities expand beyond any configuration "
                f"({err}); refused before SUMO reads it"
            ) from None


def _sumo_options(path: Path, data: bytes) -> list[tuple[str, str, str]]:
    """(section, option, value) of every option SUMO reads in ``path`` (its
    ``--save-configuration``: full names, file options absolute); SUMO's errors refused
    in one line. Cached by path and content (about 0.07 s a call)."""
    key = (str(path), hashlib.sha256(data).hexdigest())
    if key in _NORMALISED:
        return _NORMALISED[key]
    import sumolib

    with tempfile.TemporaryDirectory(prefix="hsc-cosim-sumocfg-") as tmp:
        out = Path(tmp) / "read.sumocfg"
        proc = subprocess.run(
            [sumolib.checkBinary("sumo"), "-c", str(path), "--save-configuration", str(out)],
            cwd=tmp,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            errors="replace",
        )
        reason = sumo_errors(proc.stdout + proc.stderr)
        if reason or proc.returncode or not out.is_file():
            raise SumocfgError(
                f"{path}: SUMO refuses it: {reason or f'exit status {proc.returncode}'}"
            )
        rows = [
            (section.tag, el.tag, el.get("value", ""))
            for section in ET.parse(out).getroot()
            for el in section
        ]
    _NORMALISED[key] = rows
    return rows


def sumo_errors(text: str) -> str:
    """SUMO's error messages in ``text`` (its output or log) as one line, without the
    generic lines that follow them ("Could not load configuration", "Quitting")."""
    lines, keep = [], False
    for line in text.splitlines():
        if line.startswith("Error: "):
            keep = not re.match(
                r"Error: (Could not load configuration|Could not parse "
                r"commandline options)",
                line,
            )
            if keep:
                lines.append(line.removeprefix("Error: ").strip())
        elif keep and line.startswith(" ") and line.strip():
            lines[-1] += " " + line.strip()
        else:
            keep = False
    return "; ".join(lines)


def vehicle_types(cfg: SumoConfig) -> dict[str, str]:
    """vType id -> vClass of every type the configuration's route and additional files
    (and the files they include) define (SUMO's default type, a passenger car, when a
    vehicle, flow or trip names none); :class:`SumocfgError` if a file is not XML."""
    types: dict[str, str] = {}
    for f in cfg.xml_inputs():
        for inc in included(f):
            types |= scan(inc).types
    return types


def equipped(vehicle_id: str, seed: int, share: float) -> bool:
    """Whether ``vehicle_id`` carries the chain at ``share`` (0 to 1) for ``seed``.

    Each vehicle's number in [0, 1) comes from SHA-256 of the seed and its id, and a
    vehicle is equipped when its number is below the share: the same vehicles, whatever
    else happens in the run, and the set at 2 % inside the set at 5 % and at 10 %
    (common random numbers across rates).
    """
    digest = hashlib.sha256(f"{seed}\0{vehicle_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64 < share


def check_equipped(cfg: SumoConfig, types: Sequence[str], classes: Sequence[str]) -> None:
    """:class:`SumocfgError` (one line) unless some vehicle type of ``cfg`` is of one of
    ``types`` and ``classes`` (empty: any), or when ``types`` names a type it lacks."""
    known = vehicle_types(cfg)
    missing = [t for t in types if t not in known]
    if missing:
        raise SumocfgError(
            f"{cfg.path}: equipped.types: no vType {missing[0]!r} in its route "
            f"or additional files (they define {', '.join(sorted(known))})"
        )
    if not any(
        (not types or t in types) and (not classes or c in classes) for t, c in known.items()
    ):
        raise SumocfgError(
            f"{cfg.path}: equipped: no vehicle type is of classes "
            f"{', '.join(classes)}" + (f" among {', '.join(types)}" if types else "")
        )


def check_route(cfg: SumoConfig, route: Sequence[str]) -> None:
    """:class:`SumocfgError` unless every edge of ``route`` is in the network and each
    leads to the next (the time-space figure's road)."""
    if not route:
        return
    import sumolib

    net = sumolib.net.readNet(str(cfg.inputs["net-file"][0]))
    for a, b in zip((None, *route), route, strict=False):
        if not net.hasEdge(b):
            raise SumocfgError(f"{cfg.path}: metrics.route: no edge {b!r} in its network")
        if a is not None and net.getEdge(b) not in net.getEdge(a).getOutgoing():
            raise SumocfgError(f"{cfg.path}: metrics.route: edge {b!r} does not follow {a!r}")


def input_files(cfg: SumoConfig) -> list[Path]:
    """Every file SUMO reads for ``cfg``: the configuration, the files its options name
    (a folder's files), and the files the route and additional files include or name."""
    files: list[Path] = [cfg.path]
    for name, paths in cfg.inputs.items():
        for p in paths:
            files += (
                sorted(q for q in p.rglob("*") if q.is_file()) if name == "phemlight-path" else [p]
            )
    for f in cfg.xml_inputs():
        for inc in included(f):
            files += [inc] + [p.absolute() for e, _, p in scan(inc).inputs if e not in INCLUDES]
    return list(dict.fromkeys(files))


def input_digests(cfg: SumoConfig) -> dict[str, str]:
    """SHA-256 of a configuration and of every file SUMO reads for it (:func:`input_files`),
    by absolute path (``run.json`` ``inputs`` and a study's ``study.json``: an edited route
    file makes another study)."""
    return {str(f): sha256(f) for f in input_files(cfg)}
