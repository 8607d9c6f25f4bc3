"""A researcher's own SUMO scenario: its ``.sumocfg`` read, checked and run from a run directory.

:func:`read_sumocfg` reads a configuration as SUMO does (an XML file of sections whose
elements are options with a ``value``; relative paths are relative to the file) and refuses
what cannot be run here in one line (:class:`SumocfgError`): a missing or unreadable file,
an input file it names that does not exist, options a co-simulation cannot honour (a
remote port: SUMO would wait for another client). :func:`stage` writes the copy SUMO runs:
inputs by absolute path, additional files copied into the run directory (their own outputs
land there, never beside the user's files), the configuration's own outputs redirected
into the run directory, GUI-only options dropped. :func:`equipped` draws which vehicles
carry the chain, per vehicle id, so that the equipped sets of two shares are nested.
"""

from __future__ import annotations

import hashlib
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hsc_cosim.files import sha256

INPUT_OPTIONS = ("net-file", "route-files", "additional-files", "weight-files",
                 "load-state")  # fmt: skip
"""Options whose values are input files (comma-separated lists)."""
COPIED_OPTIONS = ("additional-files",)
"""Inputs copied into the run directory: an additional file names its own outputs,
relative to itself."""
REFUSED_OPTIONS = {"remote-port": "SUMO would wait for a TraCI client",
                   "num-clients": "SUMO would wait for TraCI clients"}  # fmt: skip
GUI_ONLY = ("gui-settings-file", "start", "quit-on-end", "game", "window-size",
            "window-pos", "registry-viewport", "demo", "tracker-interval")  # fmt: skip


class SumocfgError(ValueError):
    """A configuration that cannot be run; the message is one line naming the file."""


@dataclass(frozen=True)
class SumoConfig:
    """A ``.sumocfg``: its path, its options (name -> value as written) and its inputs."""

    path: Path
    options: dict[str, str]
    inputs: dict[str, list[Path]] = field(default_factory=dict)
    """Each input option's files, absolute."""

    def number(self, name: str) -> float | None:
        """An option's value as a number (SUMO's ``begin``, ``end``, ``step-length``)."""
        value = self.options.get(name)
        try:
            return None if value is None else float(value)
        except ValueError:
            raise SumocfgError(f"{self.path}: {name}: not a number ({value!r})") from None

    def input_files(self) -> list[Path]:
        """Every input file, in option order (hashed into the run's manifest)."""
        return [p for files in self.inputs.values() for p in files]


def read_sumocfg(path: str | Path) -> SumoConfig:
    """Read and check ``path`` (see the module docstring); :class:`SumocfgError` if not."""
    path = Path(path)
    if not path.is_file():
        raise SumocfgError(f"{path}: no such SUMO configuration file")
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, UnicodeDecodeError) as err:
        raise SumocfgError(f"{path}: not a SUMO configuration ({err})") from None
    if root.tag != "configuration":
        raise SumocfgError(f"{path}: not a SUMO configuration (its root is <{root.tag}>)")
    options: dict[str, str] = {}
    for section in root:
        for el in section if len(section) else [section]:
            if "value" in el.attrib:
                options[el.tag] = el.attrib["value"]
    for name, why in REFUSED_OPTIONS.items():
        if name in options:
            raise SumocfgError(f"{path}: {name}: cannot be honoured ({why})")
    if "net-file" not in options:
        raise SumocfgError(f"{path}: names no net-file")
    inputs = {}
    for name in INPUT_OPTIONS:
        if name in options:
            files = [(path.parent / f.strip()).resolve() for f in options[name].split(",")
                     if f.strip()]  # fmt: skip
            for f in files:
                if not f.is_file():
                    raise SumocfgError(f"{path}: {name}: {f} does not exist")
            inputs[name] = files
    return SumoConfig(path.resolve(), options, inputs)


def is_output(name: str) -> bool:
    """Whether option ``name`` names an output file (``*-output``, ``log``, ...)."""
    return name.endswith("-output") or name in ("log", "message-log", "error-log",
                                                 "save-state.files")  # fmt: skip


def stage(cfg: SumoConfig, sumo_dir: Path, dropped: Collection[str] = frozenset(),
          additional: Sequence[Path] = ()) -> tuple[Path, dict]:  # fmt: skip
    """Write the configuration SUMO runs into ``sumo_dir`` (see the module docstring).

    ``dropped`` names options the session sets itself (its own outputs, its timing);
    ``additional`` are the session's own additional files, loaded after the
    configuration's.
    Returns the staged file and what was changed (``run.json`` ``sumocfg``): options
    dropped, outputs redirected, files copied.
    """
    sumo_dir = sumo_dir.absolute()  # SUMO reads a configuration's paths relative to it
    additional = [Path(f).absolute() for f in additional]
    sumo_dir.mkdir(parents=True, exist_ok=True)
    changes: dict = {"dropped": [], "redirected": {}, "copied": []}
    root = ET.Element("configuration")
    section = ET.SubElement(root, "options")
    for name, value in cfg.options.items():
        if name in GUI_ONLY or name in dropped:
            changes["dropped"].append(name)
            continue
        if name in cfg.inputs:
            files = cfg.inputs[name]
            if name in COPIED_OPTIONS:
                staged = []
                for f in files:
                    rel = _relative(f, cfg.path.parent)
                    target = sumo_dir / "inputs" / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(f, target)
                    changes["copied"].append(str(rel))
                    staged.append(target)
                files = staged
            value = ",".join(str(f) for f in files)
        elif is_output(name):
            target = sumo_dir / "outputs" / Path(value).name
            target.parent.mkdir(exist_ok=True)
            changes["redirected"][name] = str(target.relative_to(sumo_dir.parent))
            value = str(target)
        if name == "additional-files" and additional:
            value = ",".join([value, *map(str, additional)])
        ET.SubElement(section, name, value=value)
    if additional and "additional-files" not in cfg.options:
        ET.SubElement(section, "additional-files", value=",".join(map(str, additional)))
    staged_cfg = sumo_dir / "scenario.sumocfg"
    ET.ElementTree(root).write(staged_cfg, encoding="utf-8", xml_declaration=True)
    return staged_cfg, changes


def _relative(f: Path, base: Path) -> Path:
    """``f`` relative to ``base`` when inside it, else under ``outside/`` by its name."""
    try:
        return f.relative_to(base.resolve())
    except ValueError:
        return Path("outside") / f.name


def equipped(vehicle_id: str, seed: int, share: float) -> bool:
    """Whether ``vehicle_id`` carries the chain at ``share`` (0 to 1) for ``seed``.

    Each vehicle's number in [0, 1) comes from SHA-256 of the seed and its id, and a
    vehicle is equipped when its number is below the share: the same vehicles, whatever
    else happens in the run, and the set at 2 % inside the set at 5 % and at 10 %
    (common random numbers across rates).
    """
    digest = hashlib.sha256(f"{seed}\0{vehicle_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64 < share


DEFAULT_TYPE = "DEFAULT_VEHTYPE"  # SUMO's type of a vehicle that names none (passenger)


def vehicle_types(cfg: SumoConfig) -> dict[str, str]:
    """vType id -> vClass of every type the configuration's route and additional files
    define (SUMO's default type, a passenger car, when a vehicle, flow or trip names
    none); :class:`SumocfgError` if a file is not XML."""
    types: dict[str, str] = {}
    for f in cfg.inputs.get("route-files", []) + cfg.inputs.get("additional-files", []):
        try:
            for _, el in ET.iterparse(f):
                if el.tag == "vType":
                    types[el.get("id", "")] = el.get("vClass", "passenger")
                elif el.tag in ("vehicle", "flow", "trip") and el.get("type") is None:
                    types.setdefault(DEFAULT_TYPE, "passenger")
                el.clear()
        except ET.ParseError as err:
            raise SumocfgError(f"{f}: not valid XML ({err})") from None
    return types


def check_equipped(cfg: SumoConfig, types: Sequence[str], classes: Sequence[str]) -> None:
    """:class:`SumocfgError` (one line) unless some vehicle type of ``cfg`` is of one of
    ``types`` and ``classes`` (empty: any), or when ``types`` names a type it lacks."""
    known = vehicle_types(cfg)
    missing = [t for t in types if t not in known]
    if missing:
        raise SumocfgError(f"{cfg.path}: equipped.types: no vType {missing[0]!r} in its route "
                           f"or additional files (they define {', '.join(sorted(known))})")
    if not any((not types or t in types) and (not classes or c in classes)
               for t, c in known.items()):  # fmt: skip
        raise SumocfgError(f"{cfg.path}: equipped: no vehicle type is of classes "
                           f"{', '.join(classes)}" + (f" among {', '.join(types)}" if types
                                                      else ""))  # fmt: skip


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


def input_digests(cfg: SumoConfig) -> dict[str, str]:
    """SHA-256 of a configuration and of every input file it names, by absolute path
    (``run.json`` ``inputs`` and a study's ``study.json``: an edited route file makes
    another study)."""
    return {str(f): sha256(f) for f in (cfg.path, *cfg.input_files())}
