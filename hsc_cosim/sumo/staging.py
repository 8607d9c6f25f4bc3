"""A configuration staged into a run directory: the copy SUMO runs, with every
output redirected into the run (never beside the user's files) and the additional
files that write outputs rewritten."""

from __future__ import annotations

import gzip
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from xml.parsers import expat

from hsc_cosim.scenario.sumo_files import (
    CWD_INPUTS,
    DETECTOR_OUTPUTS,
    FILE_INPUTS,
    INCLUDES,
    SumocfgError,
    feed_file,
    included,
    scan,
    xml_parser,
)
from hsc_cosim.scenario.sumo_options import (
    CWD_RELATIVE,
    META_OPTIONS,
    OUTPUT_OPTIONS,
    OVERRIDDEN_OPTIONS,
    UNWRITTEN,
    split_files,
)
from hsc_cosim.scenario.sumocfg import SumoConfig


class _Outputs:
    """Where each output goes: ``sumo/outputs/NAME``, one file per distinct original path
    (SUMO writes two outputs of one path into one file), names made unique."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.targets: dict[str, Path] = {}

    def target(self, original: str) -> str:
        if original in UNWRITTEN:
            return original
        original = os.path.normpath(original)
        if original not in self.targets:
            name = Path(original).name or "output"
            taken = {t.name for t in self.targets.values()}
            stem, dot, suffix = name.partition(".")
            k = 1
            while name in taken:
                k += 1
                name = f"{stem}-{k}{dot}{suffix}"
            self.folder.mkdir(parents=True, exist_ok=True)
            self.targets[original] = self.folder / name
        return str(self.targets[original])


def stage(
    cfg: SumoConfig,
    sumo_dir: Path,
    dropped: Collection[str] = frozenset(),
    additional: Sequence[Path] = (),
) -> tuple[Path, dict]:
    """Write the configuration SUMO runs into ``sumo_dir`` (see the module docstring).

    ``dropped`` names options the session sets itself (its own outputs, its timing);
    ``additional`` are the session's own additional files, loaded after the
    configuration's. Nothing is written outside ``sumo_dir``.
    Returns the staged file and what was changed (``run.json`` ``sumocfg``): options
    ``dropped`` and ``overridden`` (with the reason), outputs ``redirected`` (each to its
    file in the run directory) and additional files ``copied`` (rewritten).
    """
    sumo_dir = sumo_dir.absolute()  # SUMO reads a configuration's paths relative to it
    run_dir = sumo_dir.parent
    sumo_dir.mkdir(parents=True, exist_ok=True)
    changes: dict = {"dropped": [], "overridden": {}, "redirected": {}, "copied": {}}
    outputs = _Outputs(sumo_dir / "outputs")
    root = ET.Element("configuration")
    section = ET.SubElement(root, "options")
    files = [
        *_stage_additional(cfg, sumo_dir / "inputs", outputs, changes, run_dir),
        *(str(Path(f).absolute()) for f in additional),
    ]
    for name, value in cfg.options.items():
        if cfg.sections.get(name) == "gui_only" or name in dropped or name in META_OPTIONS:
            changes["dropped"].append(name)
            continue
        if name in OVERRIDDEN_OPTIONS:
            changes["overridden"][name] = f"{value} -> SUMO's default: {OVERRIDDEN_OPTIONS[name]}"
            continue
        if name == "additional-files":
            value = ",".join(files)
        elif name in OUTPUT_OPTIONS:
            base = Path.cwd() if name in CWD_RELATIVE else cfg.path.parent
            names = [
                outputs.target(str(base / f) if f not in UNWRITTEN else f)
                for f in split_files(value)
            ]
            value = ",".join(names)
            changes["redirected"][name] = ",".join(_rel(n, run_dir) for n in names)
        ET.SubElement(section, name, value=value)
    if files and "additional-files" not in cfg.options:
        ET.SubElement(section, "additional-files", value=",".join(files))
    staged_cfg = sumo_dir / "scenario.sumocfg"
    ET.ElementTree(root).write(staged_cfg, encoding="utf-8", xml_declaration=True)
    return staged_cfg, changes


def _rel(name: str, run_dir: Path) -> str:
    return name if name in UNWRITTEN else str(Path(name).relative_to(run_dir))


def _stage_additional(
    cfg: SumoConfig, folder: Path, outputs: _Outputs, changes: dict, run_dir: Path
) -> list[str]:
    """The additional files SUMO loads: each original (by absolute path) unless it or a
    file it includes writes an output, else its rewritten copy in ``folder``."""
    staged: dict[Path, Path] = {}

    def needs_copy(f: Path) -> bool:
        return any(scan(inc).outputs for inc in included(f))

    def copy(f: Path) -> Path:
        if f not in staged:
            name, k = f.name.removesuffix(".gz"), 1
            while (folder / name).exists():
                k += 1
                name = f"{k}-{f.name.removesuffix('.gz')}"
            folder.mkdir(parents=True, exist_ok=True)
            staged[f] = folder / name
            _rewrite(f, staged[f], outputs, changes, run_dir, copy, needs_copy)
            changes["copied"][str(f)] = str(staged[f].relative_to(run_dir))
        return staged[f]

    names = split_files(cfg.options.get("additional-files", ""))
    return [
        str(copy(f)) if needs_copy(f) else name  # the name as given: SUMO decodes it
        for name, f in zip(names, cfg.inputs.get("additional-files", []), strict=True)
    ]


def _rewrite(
    src: Path,
    dst: Path,
    outputs: _Outputs,
    changes: dict,
    run_dir: Path,
    copy: Callable[[Path], Path],
    needs_copy: Callable[[Path], bool],
) -> None:
    """Copy the additional file ``src`` to ``dst`` element by element (streamed): outputs
    into the run, inputs by absolute path (an include that writes outputs: its copy)."""
    parser = xml_parser(src)
    parser.ordered_attributes = True
    parser.buffer_text = True
    with open(dst, "w", encoding="utf-8") as out:
        out.write('<?xml version="1.0" encoding="UTF-8"?>\n')
        pending = False  # a start tag written without its ">"

        def close_tag() -> None:
            nonlocal pending
            if pending:
                out.write(">")
                pending = False

        def start(name: str, attrs: list[str]) -> None:
            nonlocal pending
            close_tag()
            values = dict(zip(attrs[::2], attrs[1::2], strict=True))
            for i in range(0, len(attrs), 2):
                attr, value = attrs[i], attrs[i + 1]
                if DETECTOR_OUTPUTS.get(name) == attr and value:
                    target = outputs.target(
                        value if value in UNWRITTEN else os.path.normpath(src.parent / value)
                    )
                    ident = values.get("id")
                    where = f"{src}: {name}" + (f" {ident}" if ident else "") + f" {attr}"
                    changes["redirected"][where] = _rel(target, run_dir)
                    attrs[i + 1] = target
                elif FILE_INPUTS.get(name) == attr and value:
                    target_in = Path(os.path.normpath(src.parent / value))
                    if name in INCLUDES and needs_copy(target_in):
                        target_in = copy(target_in)
                    attrs[i + 1] = str(target_in)
                elif CWD_INPUTS.get(name) == attr and value:
                    attrs[i + 1] = str(Path(value).absolute())
            out.write(
                f"<{name}"
                + "".join(
                    f' {a}="{_attr(v)}"' for a, v in zip(attrs[::2], attrs[1::2], strict=True)
                )
            )
            pending = True

        def end(name: str) -> None:
            nonlocal pending
            if pending:
                out.write("/>")
                pending = False
            else:
                out.write(f"</{name}>")

        def text(data: str) -> None:
            close_tag()
            out.write(data.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))

        parser.StartElementHandler = start
        parser.EndElementHandler = end
        parser.CharacterDataHandler = text
        try:
            feed_file(parser, src)
        except (expat.ExpatError, EOFError, gzip.BadGzipFile) as err:
            raise SumocfgError(f"{src}: not valid XML ({err})") from None
        out.write("\n")


def _attr(value: str) -> str:
    """An attribute value escaped for double quotes (white space kept as written)."""
    for a, b in (
        ("&", "&amp;"),
        ("<", "&lt;"),
        (">", "&gt;"),
        ('"', "&quot;"),
        ("\n", "&#10;"),
        ("\r", "&#13;"),
        ("\t", "&#9;"),
    ):
        value = value.replace(a, b)
    return value
