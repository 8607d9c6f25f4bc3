"""A researcher's own SUMO scenario: its ``.sumocfg`` read as SUMO reads it, checked and staged.

:func:`read_sumocfg` lets SUMO itself read the configuration: ``sumo -c FILE
--save-configuration OUT`` writes every option the file sets under its full name (file
options absolute, relative to the file), or fails with SUMO's own reason (an unknown or
duplicated option, a value of the wrong type). So whatever SUMO accepts is read as SUMO
reads it (any root element, ``value`` or ``v`` attributes or the element's text,
synonyms such as ``n``, ``net``, ``r`` and ``routes``, options at any depth), and what it
refuses is refused with its reason, in one line (:class:`SumocfgError`). Before SUMO sees
it the file must be a regular file of at most :data:`MAX_SUMOCFG_BYTES` without external
entities or runaway entity expansion (SUMO's XML reader expands entities without a limit).
The route and additional files are read once, streamed (:func:`scan`): their vehicle
types, the files they include and the outputs their detectors write. Options a
co-simulation cannot honour are refused (:data:`REFUSED_OPTIONS`).

:func:`stage` writes the configuration SUMO runs into the run directory: inputs by
absolute path; every output (the configuration's own and the ``file``, ``dest`` and
``output`` of the detectors and edge data its additional files define, at any include
depth) redirected into ``sumo/outputs/``, one file per distinct original path; the
additional files that name outputs copied, rewritten, into ``sumo/inputs/``; GUI-only
options dropped; the options that would change the session's own recording overridden
(:data:`OVERRIDDEN_OPTIONS`). :func:`equipped` draws which vehicles carry the chain, per
vehicle id, so that the equipped sets of two shares are nested.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import re
import stat
import subprocess
import tempfile
import urllib.parse
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO
from xml.parsers import expat

from hsc_cosim.storage.atomic import sha256

MAX_SUMOCFG_BYTES = 1_000_000
"""The largest configuration read (SUMO's own are a few kB; a bigger one is refused
before anything parses it)."""


INPUT_OPTIONS = (
    "net-file",
    "route-files",
    "additional-files",
    "weight-files",
    "load-state",
    "device.ssm.filter-edges.input-file",
    "device.fcd-replay.files",
    "astar.all-distances",
    "astar.landmark-distances",
    "phemlight-path",
)
"""SUMO 1.28's file options that SUMO reads (comma-separated lists; ``phemlight-path`` is a
folder). Options of the ``gui_only`` section are dropped, inputs or not."""


OUTPUT_OPTIONS = (
    "netstate-dump",
    "emission-output",
    "battery-output",
    "elechybrid-output",
    "chargingstations-output",
    "overheadwiresegments-output",
    "substations-output",
    "fcd-output",
    "person-fcd-output",
    "full-output",
    "queue-output",
    "vtk-output",
    "amitran-output",
    "summary-output",
    "person-summary-output",
    "tripinfo-output",
    "personinfo-output",
    "vehroute-output",
    "personroute-output",
    "link-output",
    "railsignal-block-output",
    "railsignal-vehicle-output",
    "bt-output",
    "lanechange-output",
    "stop-output",
    "collision-output",
    "edgedata-output",
    "lanedata-output",
    "statistic-output",
    "deadlock-output",
    "save-state.prefix",
    "save-state.files",
    "pedestrian.jupedsim.wkt",
    "pedestrian.jupedsim.py",
    "device.rerouting.output",
    "log",
    "message-log",
    "error-log",
    "device.taxi.dispatch-algorithm.output",
    "device.taxi.idle-algorithm.output",
    "device.ssm.file",
    "device.toc.file",
)
"""SUMO 1.28's options that name files SUMO writes: every other file option
(``sumo --save-template``'s type ``FILE``), and ``device.ssm.file`` and ``device.toc.file``
(strings SUMO opens relative to the working directory)."""


FILE_OPTIONS = frozenset(
    {
        *INPUT_OPTIONS,
        *OUTPUT_OPTIONS,
        "fcd-output.filter-edges.input-file",
        "gui-settings-file",
        "edgedata-files",
        "alternative-net-file",
        "selection-file",
        "gui-testing.setting-output",
    }
) - {"device.ssm.file", "device.toc.file"}
"""The options SUMO types ``FILE`` (their values are written escaped)."""


META_OPTIONS = ("configuration-file", "save-configuration", "save-template", "save-schema")
"""Options about configurations themselves (never a simulation's)."""


CWD_RELATIVE = ("device.ssm.file", "device.toc.file")
"""Output options SUMO does not resolve against the configuration's folder."""


UNWRITTEN = ("stdout", "stderr", "/dev/null")
"""Output names SUMO writes no file for (SUMO writes ``-`` as stdout, ``NUL`` as /dev/null)."""


REFUSED_OPTIONS = {
    "remote-port": "SUMO would wait for a TraCI client",
    "num-clients": "SUMO would wait for TraCI clients",
    "mesosim": "a mesoscopic simulation moves no car by its speed: the equipped cars' "
    "speeds need SUMO's microscopic model",
}
"""Options a co-simulation cannot honour (``mesosim`` only when true)."""


OVERRIDDEN_OPTIONS = {
    "random": "the run's seed is recorded: SUMO's seed is the session's",
    "emissions.volumetric-fuel": "fuel_ml_per_km reads SUMO's fuel in mg",
    "human-readable-time": "the session reads SUMO's times in seconds",
    "tripinfo-output.write-unfinished": "the trip metrics read finished trips only",
    "tripinfo-output.write-undeparted": "the trip metrics read finished trips only",
    "output-prefix": "it would rename and move the session's own outputs",
    "output-suffix": "it would rename the session's own outputs",
    **dict.fromkeys(
        (
            "device.fcd.probability",
            "device.fcd.explicit",
            "device.fcd.deterministic",
            "device.fcd.begin",
            "device.fcd.period",
            "device.fcd.radius",
            "fcd-output.geo",
            "fcd-output.utm",
            "fcd-output.signals",
            "fcd-output.distance",
            "fcd-output.acceleration",
            "fcd-output.speed-relative",
            "fcd-output.max-leader-distance",
            "fcd-output.params",
            "fcd-output.filter-edges.input-file",
            "fcd-output.filter-shapes",
            "fcd-output.skip-empty",
        ),
        "the session records every car every step (its FCD)",
    ),
}
"""Options that would change the session's own recording and metrics: left at SUMO's
defaults, each listed with its reason in ``run.json`` ``sumocfg.overridden``."""


DETECTOR_OUTPUTS = {
    "inductionLoop": "file",
    "e1Detector": "file",
    "instantInductionLoop": "file",
    "laneAreaDetector": "file",
    "e2Detector": "file",
    "entryExitDetector": "file",
    "e3Detector": "file",
    "edgeData": "file",
    "laneData": "file",
    "routeProbe": "file",
    "vTypeProbe": "file",
    "timedEvent": "dest",
    "calibrator": "output",
}
"""Elements of an additional file that write a file, and the attribute naming it (relative
to the additional file: SUMO's ``NLHandler``)."""


FILE_INPUTS = {
    "include": "href",
    "xi:include": "href",
    "variableSpeedSign": "file",
    "rerouter": "file",
    "calibrator": "file",
}
"""Elements that name a file SUMO reads, relative to the file that holds them
(``GenericSAXHandler``'s include, ``NLTriggerBuilder::getFileName``)."""


CWD_INPUTS = {"edgeData": "edgesFile", "laneData": "edgesFile"}
"""Input files SUMO opens as named, relative to the working directory."""


INCLUDES = ("include", "xi:include")


DEFAULT_TYPE = "DEFAULT_VEHTYPE"  # SUMO's type of a vehicle that names none (passenger)


TRUE = ("1", "yes", "true", "on", "x", "t")
"""SUMO's spellings of true (``StringUtils::toBool``, any case)."""


CHUNK_BYTES = 1 << 20


class SumocfgError(ValueError):
    """A configuration that cannot be run; the message is one line naming the file."""


@dataclass(frozen=True)
class FileScan:
    """What one route or additional file holds (:func:`scan`)."""

    types: dict[str, str]
    """vType id -> vClass (SUMO's default type when a vehicle, trip or flow names none)."""
    outputs: list[tuple[str, str, str, str]]
    """(element, id, attribute, value as written) of each file a detector writes."""
    inputs: list[tuple[str, str, Path]]
    """(element, attribute, path) of each file an element reads: relative to the file as
    SUMO resolves it, or (an edge data's ``edgesFile``) as written, relative to the working
    directory."""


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


def sumo_time_s(text: str) -> float:
    """A time as SUMO's ``string2time`` reads it: seconds, ``h:m:s`` or ``d:h:m:s`` (each part
    itself a time), rounded to SUMO's millisecond; ``ValueError`` if SUMO would refuse it."""
    if ":" not in text:
        return round(_sumo_double(text) * 1000.0) / 1000.0
    parts = [p for p in text.split(":") if p]  # SUMO's StringTokenizer skips empty tokens
    if len(parts) not in (3, 4):
        raise ValueError(text)
    scale = (86400.0, 3600.0, 60.0, 1.0)[4 - len(parts) :]
    return round(sum(s * sumo_time_s(p) for s, p in zip(scale, parts, strict=True)) * 1000) / 1000


_DOUBLE = re.compile(
    r"\s*[+-]?(\d+\.?\d*([eE][+-]?\d+)?|\.\d+([eE][+-]?\d+)?|inf(inity)?|nan)", re.IGNORECASE
)


def _sumo_double(text: str) -> float:
    """``StringUtils::toDouble``: C's strtod over the whole string (leading blanks only)."""
    if not _DOUBLE.fullmatch(text):
        raise ValueError(text)
    return float(text)


_NORMALISED: dict[tuple[str, str], list[tuple[str, str, str]]] = {}
"""SUMO's reading of a configuration, by path and content (one ``sumo`` process each)."""


_SCANS: dict[tuple[str, int, int], FileScan] = {}
"""Each route and additional file's scan, by path, size and modification time."""


def read_sumocfg(path: str | os.PathLike) -> SumoConfig:
    """Read and check ``path`` (see the module docstring); :class:`SumocfgError` if not."""
    path = Path(path)
    data = _read_bounded(path)
    _screen(data, path)
    path = path.resolve()
    rows = _sumo_options(path, data)
    options = {
        name: _unescaped(value) if name in FILE_OPTIONS else value for _, name, value in rows
    }
    sections = {name: section for section, name, _ in rows}
    for name, why in REFUSED_OPTIONS.items():
        if name in options and (name != "mesosim" or _true(options[name])):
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
        _check_root(f)
    for f in cfg.xml_inputs():
        for inc in included(f):
            for _, attr, target in scan(inc).inputs:
                if not target.absolute().exists():
                    raise SumocfgError(f"{inc}: {attr}: {target} does not exist")
    return cfg


def _unescaped(value: str) -> str:
    """A file option as the configuration gave it: SUMO writes spaces, ``;`` and ``%`` of
    file names as ``%20``, ``%3b`` and ``%25`` (``Option_FileName::getValueString``)."""
    return re.sub(r"%(20|25|3[bB])", lambda m: {"20": " ", "25": "%"}.get(m[1], ";"), value)


def read_path(name: str) -> Path:
    """The file SUMO reads for file name ``name``: percent escapes decoded (SUMO reads a
    configuration's ``q%20r.net.xml`` from ``q r.net.xml``)."""
    return Path(urllib.parse.unquote(name) if "%" in name else name)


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
    parser = _parser(path)
    try:
        parser.Parse(data, True)
    except expat.ExpatError as err:
        if err.code == expat.errors.codes.get(expat.errors.XML_ERROR_AMPLIFICATION_LIMIT_BREACH):
            raise SumocfgError(
                f"{path}: its entities expand beyond any configuration "
                f"({err}); refused before SUMO reads it"
            ) from None


def _parser(where: Path) -> expat.XMLParserType:
    """An expat parser that refuses external entities (their text is never read)."""
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)

    def entity(name, is_parameter, value, base, system_id, public_id, notation):  # type: ignore[no-untyped-def]
        if system_id is not None or public_id is not None:
            raise SumocfgError(f"{where}: external entity {name!r} ({system_id}): not read")

    parser.EntityDeclHandler = entity
    return parser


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


def split_files(value: str) -> list[str]:
    """A file option's list (SUMO separates files by commas)."""
    return [f.strip() for f in value.split(",") if f.strip()]


def _true(value: str) -> bool:
    return value.strip().lower() in TRUE


def _open_xml(f: Path) -> BinaryIO:
    """``f`` for reading, decompressed when gzipped (SUMO reads either, by content)."""
    raw = open(f, "rb")  # returned open
    if raw.read(2) == b"\x1f\x8b":
        raw.seek(0)
        return gzip.GzipFile(fileobj=raw)  # type: ignore[return-value]
    raw.seek(0)
    return raw


_OPENERS = re.compile(rb"<!--|<!\[CDATA\[|<\?")


_CLOSERS = {b"<!--": b"-->", b"<![CDATA[": b"]]>", b"<?": b"?>"}


class _CommentFilter:
    """Drop XML comments from a byte stream, chunk by chunk (not inside CDATA sections or
    processing instructions, where ``<!--`` is text): expat scans a comment it has not
    finished again with every chunk (a 200 MB comment took minutes), and no reader here
    needs one. ASCII-compatible encodings only (SUMO's files: UTF-8, ISO-8859-1)."""

    def __init__(self) -> None:
        self.tail = b""
        self.inside: bytes | None = None  # the construct being passed: its opener

    def feed(self, data: bytes, final: bool = False) -> bytes:
        buf, out, i = self.tail + data, [], 0
        while True:
            if self.inside is None:
                m = _OPENERS.search(buf, i)
                if m is None:
                    cut = len(buf) if final else max(i, len(buf) - 8)  # an opener split
                    out.append(buf[i:cut])
                    i = cut
                    break
                self.inside = m[0]
                out.append(buf[i : m.start() if m[0] == b"<!--" else m.end()])
                i = m.end()
            else:
                closer = _CLOSERS[self.inside]
                k = buf.find(closer, i)
                if k < 0:
                    cut = len(buf) if final else max(i, len(buf) - len(closer) + 1)
                    if self.inside != b"<!--":
                        out.append(buf[i:cut])
                    elif final:
                        out.append(b"<!--")  # unterminated: the parser says so
                    i = cut
                    break
                if self.inside != b"<!--":
                    out.append(buf[i : k + len(closer)])
                i, self.inside = k + len(closer), None
        self.tail = buf[i:]
        return b"".join(out)


def _feed(parser: expat.XMLParserType, f: Path) -> None:
    """Stream ``f`` through ``parser`` in chunks, comments dropped (:class:`_CommentFilter`),
    Python between the chunks (Ctrl-C and SIGTERM are honoured). expat scans any token it
    has not finished again with each chunk: while one is pending (a long text) the chunks
    double, so the rescans stay within twice its length."""
    size, mark = CHUNK_BYTES, -1
    comments = _CommentFilter()
    with _open_xml(f) as stream:
        while chunk := stream.read(size):
            data = comments.feed(chunk)
            parser.Parse(data, False)
            stuck = bool(data) and parser.CurrentByteIndex == mark
            mark = parser.CurrentByteIndex
            size = size * 2 if stuck else CHUNK_BYTES
        parser.Parse(comments.feed(b"", final=True), True)


def _check_root(f: Path) -> None:
    """:class:`SumocfgError` unless ``f`` begins as XML (its root element; the network is
    read to its first element only: SUMO reads the rest)."""

    class Root(Exception):
        pass

    parser = _parser(f)

    def start(name, attrs):  # type: ignore[no-untyped-def]
        raise Root

    parser.StartElementHandler = start
    try:
        _feed(parser, f)
    except Root:
        return
    except (expat.ExpatError, OSError, EOFError, gzip.BadGzipFile) as err:
        raise SumocfgError(f"{f}: not valid XML ({err})") from None


def scan(f: Path) -> FileScan:
    """The vehicle types, the outputs and the inputs of the route or additional file ``f``
    (streamed; cached by path, size and modification time); :class:`SumocfgError` if it is
    not XML."""
    st = f.stat()
    key = (str(f), st.st_size, st.st_mtime_ns)
    if key in _SCANS:
        return _SCANS[key]
    types: dict[str, str] = {}
    outputs: list[tuple[str, str, str, str]] = []
    inputs: list[tuple[str, str, Path]] = []
    parser = _parser(f)
    parser.buffer_text = True

    def start(name: str, attrs: dict[str, str]) -> None:
        if name == "vType":
            types[attrs.get("id", "")] = attrs.get("vClass", "passenger")
        elif name in ("vehicle", "flow", "trip") and attrs.get("type") is None:
            types.setdefault(DEFAULT_TYPE, "passenger")
        if name in DETECTOR_OUTPUTS and DETECTOR_OUTPUTS[name] in attrs:
            outputs.append(
                (name, attrs.get("id", ""), DETECTOR_OUTPUTS[name], attrs[DETECTOR_OUTPUTS[name]])
            )
        if name in FILE_INPUTS and attrs.get(FILE_INPUTS[name]):
            inputs.append((name, FILE_INPUTS[name], f.parent / read_path(attrs[FILE_INPUTS[name]])))
        if name in CWD_INPUTS and attrs.get(CWD_INPUTS[name]):  # made absolute where used
            inputs.append((name, CWD_INPUTS[name], Path(attrs[CWD_INPUTS[name]])))

    parser.StartElementHandler = start
    try:
        _feed(parser, f)
    except (expat.ExpatError, EOFError, gzip.BadGzipFile) as err:
        raise SumocfgError(f"{f}: not valid XML ({err})") from None
    inputs = [(e, a, Path(os.path.normpath(p)) if p.is_absolute() else p) for e, a, p in inputs]
    result = FileScan(types, outputs, inputs)
    _SCANS[key] = result
    return result


def included(f: Path, _seen: tuple[Path, ...] = ()) -> Iterator[Path]:
    """``f`` and every file it includes, at any depth (SUMO parses an include where it
    stands); :class:`SumocfgError` for a file that includes itself or a missing one."""
    if f in _seen:
        raise SumocfgError(f"{_seen[-1]}: includes {f}, which includes it again")
    yield f
    for element, _, target in scan(f).inputs:
        if element in INCLUDES:
            if not target.is_file():
                raise SumocfgError(f"{f}: include: {target} does not exist")
            yield from included(target, (*_seen, f))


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
