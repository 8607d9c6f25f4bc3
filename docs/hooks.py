"""MkDocs hooks: the reference pages are generated from the code, and every scenario key
the pages name must exist, so a stale page fails ``mkdocs build --strict``.

- ``<!-- generated: cli-reference -->``: every command's ``--help``;
- ``<!-- generated: scenario-keys -->``: every scenario key of the ring, highway and
  sumocfg models with its default, bounds and description;
- any backticked dotted key of a scenario section (```traffic.tau_s```) that is not a key
  of either model is logged as a warning (an error under ``--strict``).
"""

from __future__ import annotations

import logging
import re

log = logging.getLogger("mkdocs.plugins.hsc_cosim")
FILE_SUFFIXES = {
    "json",
    "csv",
    "md",
    "py",
    "yaml",
    "xml",
    "parquet",
    "png",
    "pdf",
    "html",
    "log",
    "txt",
    "sumocfg",
}
KEY = re.compile(r"`([a-z_]+(?:\.[A-Za-z_][A-Za-z0-9_]*)+)(?:=[^`]*)?`")


def _cli_reference() -> str:
    from hsc_cosim.cli import parser as make_parser

    parser = make_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    parts = ["```", parser.format_help().rstrip(), "```", ""]
    for name, command in sub.choices.items():
        parts += [f"## `hsc-cosim {name}`", "", "```", command.format_help().rstrip(), "```", ""]
        nested = [a for a in command._actions if a.__class__.__name__ == "_SubParsersAction"]
        for action in nested:
            for kind, p in action.choices.items():
                parts += [
                    f"### `hsc-cosim {name} {kind}`",
                    "",
                    "```",
                    p.format_help().rstrip(),
                    "```",
                    "",
                ]
    return "\n".join(parts)


def _leaves(model: type, prefix: str = "") -> list[tuple[str, object, str, str]]:
    """``(dotted key, default, bounds, description)`` of every leaf of a pydantic model."""
    from pydantic import BaseModel

    rows = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            rows += _leaves(sub, key + ".")
            continue
        bounds = []
        for m in field.metadata:
            for attr, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                if getattr(m, attr, None) is not None:
                    bounds.append(f"{sign} {getattr(m, attr):g}")
        default = field.get_default(call_default_factory=True)
        if isinstance(default, BaseModel):
            default = default.model_dump(mode="json")
        rows.append((key, default, ", ".join(bounds), field.description or ""))
    return rows


def _keys_table() -> str:
    from hsc_cosim.scenario.open_road import HighwayScenario, SumocfgScenario
    from hsc_cosim.scenario.schema import RingScenario

    out = []
    for title, model in (
        ("Ring scenarios (`kind: ring`)", RingScenario),
        ("Highway scenarios (`kind: highway`)", HighwayScenario),
        ("SUMO configurations (`kind: sumocfg`)", SumocfgScenario),
    ):
        out += [f"### {title}", "", "| key | default | bounds | meaning |", "|---|---|---|---|"]
        for key, default, bounds, text in _leaves(model):
            shown = str(default).replace("|", "\\|")
            out.append(f"| `{key}` | `{shown}` | {bounds} | {text.replace('|', '/')} |")
        out.append("")
    return "\n".join(out)


def _known_keys() -> set[str]:
    from hsc_cosim.scenario.open_road import HighwayScenario, SumocfgScenario
    from hsc_cosim.scenario.schema import RingScenario

    keys: set[str] = set()

    def walk(d: dict, prefix: str) -> None:
        for k, v in d.items():
            keys.add(prefix + k)
            if isinstance(v, dict):
                walk(v, prefix + k + ".")

    for model in (RingScenario, HighwayScenario, SumocfgScenario):
        required = {"sumocfg": ""} if model is SumocfgScenario else {}
        walk(model(**required).model_dump(mode="json"), "")
    return keys


def on_page_markdown(markdown: str, page, config, files) -> str:
    markdown = markdown.replace("<!-- generated: cli-reference -->", _cli_reference())
    markdown = markdown.replace("<!-- generated: scenario-keys -->", _keys_table())
    if "<!-- generated: changelog -->" in markdown:
        from pathlib import Path

        text = (Path(config["docs_dir"]).parent / "CHANGELOG.md").read_text(encoding="utf-8")
        markdown = markdown.replace(
            "<!-- generated: changelog -->", text.split("\n", 1)[1]
        )  # its title is the page's
    if page.file.src_path == "changelog.md":  # it names keys that are gone, on purpose
        return markdown
    known = _known_keys()
    sections = {k for k in known if "." not in k}
    for match in KEY.finditer(markdown):
        key = match.group(1)
        if key.rsplit(".", 1)[-1] in FILE_SUFFIXES:  # `metrics.json` is a file, not a key
            continue
        if key.split(".")[0] in sections and key not in known:
            log.warning(
                "%s names the scenario key %r, which does not exist", page.file.src_path, key
            )
    return markdown
