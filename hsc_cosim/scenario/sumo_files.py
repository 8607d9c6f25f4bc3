"""The route and additional files of a SUMO configuration, read as SUMO reads them.

Streamed with expat (gzipped or not, comments dropped, external entities refused): each
file's vehicle types, the files it includes or reads and the outputs its detectors write
(SUMO's ``NLHandler``, ``GenericSAXHandler``), for :mod:`hsc_cosim.scenario.sumocfg` and
the staging of a run (:mod:`hsc_cosim.sumo.staging`).
"""

from __future__ import annotations

import gzip
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO
from xml.parsers import expat

from hsc_cosim.scenario.sumo_options import read_path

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


_SCANS: dict[tuple[str, int, int], FileScan] = {}
"""Each route and additional file's scan, by path, size and modification time."""


def xml_parser(where: Path) -> expat.XMLParserType:
    """An expat parser that refuses external entities (their text is never read)."""
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)

    def entity(name, is_parameter, value, base, system_id, public_id, notation):  # type: ignore[no-untyped-def]
        if system_id is not None or public_id is not None:
            raise SumocfgError(f"{where}: external entity {name!r} ({system_id}): not read")

    parser.EntityDeclHandler = entity
    return parser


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


def feed_file(parser: expat.XMLParserType, f: Path) -> None:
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


def check_root(f: Path) -> None:
    """:class:`SumocfgError` unless ``f`` begins as XML (its root element; the network is
    read to its first element only: SUMO reads the rest)."""

    class Root(Exception):
        pass

    parser = xml_parser(f)

    def start(name, attrs):  # type: ignore[no-untyped-def]
        raise Root

    parser.StartElementHandler = start
    try:
        feed_file(parser, f)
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
    parser = xml_parser(f)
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
        feed_file(parser, f)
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
