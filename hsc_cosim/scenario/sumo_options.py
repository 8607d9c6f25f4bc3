"""SUMO 1.28's options as a session treats them, and how SUMO spells their values.

Which options name files SUMO reads or writes (``sumo --save-template``'s type ``FILE``),
which a co-simulation refuses or overrides, and SUMO's readings of a time, a boolean and a
file list (``StringUtils``, ``Option_FileName``), for :mod:`hsc_cosim.scenario.sumocfg`.
"""

from __future__ import annotations

import re
import urllib.parse
from pathlib import Path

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


TRUE = ("1", "yes", "true", "on", "x", "t")
"""SUMO's spellings of true (``StringUtils::toBool``, any case)."""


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


def unescaped(value: str) -> str:
    """A file option as the configuration gave it: SUMO writes spaces, ``;`` and ``%`` of
    file names as ``%20``, ``%3b`` and ``%25`` (``Option_FileName::getValueString``)."""
    return re.sub(r"%(20|25|3[bB])", lambda m: {"20": " ", "25": "%"}.get(m[1], ";"), value)


def read_path(name: str) -> Path:
    """The file SUMO reads for file name ``name``: percent escapes decoded (SUMO reads a
    configuration's ``q%20r.net.xml`` from ``q r.net.xml``)."""
    return Path(urllib.parse.unquote(name) if "%" in name else name)


def split_files(value: str) -> list[str]:
    """A file option's list (SUMO separates files by commas)."""
    return [f.strip() for f in value.split(",") if f.strip()]


def is_true(value: str) -> bool:
    """Whether SUMO reads the option value ``value`` as true (:data:`TRUE`)."""
    return value.strip().lower() in TRUE
