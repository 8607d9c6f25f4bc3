"""A report's provenance (enough to rerun the study: scenario, seeds, build, command,
machine) and its appendix (the resolved scenario)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pandas as pd

from hsc_cosim.scenario.kinds import OPEN_ROADS
from hsc_cosim.storage.atomic import read_json
from hsc_cosim.storage.rundir import PEDAL_LOSS_LIMIT_S
from hsc_cosim.studies.plan import PROVENANCE, plan_sessions, value_label


def _open_road_design(study: Path, plan: dict) -> tuple[str, dict[str, list]]:
    """An open-road study's title and its design: rates, conditions, controllers, seeds."""
    scn = plan["scenario"]
    sessions = plan_sessions(plan)
    design = {
        "rates": sorted({s.penetration for s in sessions}),
        "conditions": list(dict.fromkeys(s.condition for s in sessions)),
        "controllers": list(
            dict.fromkeys(s.controller or scn["controller"]["kind"] for s in sessions)
        ),
        "seeds": sorted({s.seed if s.seed is not None else scn["seed"] for s in sessions}),
    }

    def n(k: int, what: str) -> str:
        return f"{k} {what}" if k != 1 else f"1 {what.removesuffix('s')}"

    what = (
        f"Configuration study {study.name} (`{Path(scn['sumocfg']).name}`)"
        if plan["kind"] == "sumocfg"
        else f"Highway study {study.name}"
    )
    title = (
        f"{what}: {n(len(design['rates']), 'rates')} x "
        f"{n(len(design['conditions']), 'conditions')} x "
        f"{n(len(design['controllers']), 'controllers')} x "
        f"{n(len(design['seeds']), 'traffic seeds')}"
    )
    return title, design


def _seeds_line(plan: dict, design: dict[str, list] | None, participants: list[int]) -> str:
    """The seeds and the design: enough to draw the same traffic and people again."""
    scn = plan["scenario"]
    if design is None:
        conditions = list(dict.fromkeys(s.condition for s in plan_sessions(plan)))
        seeds = plan.get("grid", {}).get("seed")  # a --grid over the traffic seed
        traffic = (
            f"traffic seeds {', '.join(map(str, seeds))} (--grid)"
            if seeds
            else f"traffic seed {scn['seed']}"
        )
        return (
            f"- **Seeds**: {traffic} (each participant's cars and SUMO's "
            f"noise from it and the participant), population seed {scn['population']['seed']}, "
            f"participants {participants[0]}-{participants[-1]}, conditions "
            f"{', '.join(conditions)}"
        )
    drawn = (
        "SUMO's and the equipped cars' draw; the demand is the configuration's"
        if plan["kind"] == "sumocfg"
        else "SUMO's and the demand's"
    )
    return (
        f"- **Seeds**: traffic seeds {', '.join(map(str, design['seeds']))} ({drawn}), "
        f"population seed {scn['population']['seed']}; rates "
        f"{', '.join(f'{100 * r:g} %' for r in design['rates'])}, conditions "
        f"{', '.join(design['conditions'])}, controllers {', '.join(design['controllers'])}"
    )


def _command_lines(study: Path) -> list[str]:
    """The commands that made the study (``provenance.json``), where and on what machine."""
    try:
        calls = read_json(study / PROVENANCE)["invocations"]
    except (OSError, ValueError, KeyError):
        calls = []
    if not calls:
        return [
            f"- **Command**: not recorded (no `{PROVENANCE}`: a study made before "
            "provenance was kept)"
        ]
    first = calls[0]
    m = first.get("machine", {})
    return [
        f"- **Command**: `{first['command']}` in `{first['cwd']}`, started "
        f"{first['started_utc']}; scenario file `{first['scenario_file']}` (SHA-256 "
        f"`{(first.get('scenario_sha256') or '-')[:16]}`)",
        f"- **Commit**: `{first.get('commit') or 'not a git checkout'}`",
        f"- **Machine**: {m.get('platform')}, {m.get('cpu')}, {m.get('cpus')} CPUs, "
        f"Python {m.get('python')}",
        *(f"- **Resumed**: `{c['command']}`, {c['started_utc']}" for c in calls[1:]),
    ]


def _rerun_line(plan: dict, design: dict[str, list] | None, participants: list[int]) -> str:
    """How to run the study again from the report alone (a live study: with people)."""
    grid = "".join(
        f" --grid {k}={','.join(map(value_label, vs))}" for k, vs in plan.get("grid", {}).items()
    )
    if design is None:
        conditions = list(dict.fromkeys(s.condition for s in plan_sessions(plan)))
        synthetic = (
            f"`hsc-cosim study scenario.json --participants {len(participants)} "
            f"--conditions {','.join(conditions)}{grid} --out NEW_DIR`"
        )
    else:
        flags = (
            f"--penetrations {','.join(f'{r:g}' for r in design['rates'])} --conditions "
            f"{','.join(design['conditions'])} --controllers {','.join(design['controllers'])} "
            f"--traffic-seeds {','.join(map(str, design['seeds']))}"
        )
        synthetic = f"`hsc-cosim study scenario.json {flags}{grid} --out NEW_DIR`"
    if plan["drivers"] == "live":
        return (
            "- **Rerun**: people's drives cannot be rerun; the same protocol with each "
            "participant in the scenario's own order, per participant `hsc-cosim experiment "
            "scenario.json --participant K --out NEW_DIR` (the appendix saved as "
            f"`scenario.json`); synthetic participants in their place: {synthetic}"
        )
    return (
        "- **Rerun**: save the appendix as `scenario.json` and run "
        f"{synthetic} (the same seeds give identical files)"
    )


def _law_lines(study: Path, ok: pd.DataFrame) -> list[str]:
    """The plugin law the analysed sessions drove with (``run.json`` ``controller_plugin``):
    its name, where it comes from, its source's digest and the params it was given."""
    laws: dict[tuple, list[dict]] = {}
    for name in ok["session"]:
        law = read_json(study / "runs" / str(name) / "run.json").get("controller_plugin")
        if law:
            key = (law["target"], law.get("distribution"), law.get("version"), law.get("module"))
            laws.setdefault((*key, law.get("source_sha256")), []).append(law.get("params") or {})
    lines = []
    for (target, dist, version, module, digest), params in laws.items():
        source = f"{dist} {version}" if dist else "not installed"
        given = sorted({json.dumps(p, sort_keys=True) for p in params})
        lines.append(
            f"- **Controller plug-in**: `{target}` (module `{module}`, {source}, source "
            f"SHA-256 `{digest}`), params " + ", ".join(f"`{g}`" for g in given)
        )
    return lines


def provenance(study: Path, plan: dict, ok: pd.DataFrame) -> tuple[str, list[str]]:
    """The report's title and its provenance block: enough to rerun the study.

    The versions are a verified session's (``ok``), else the study manifest's build.
    """
    scn = plan["scenario"]
    sessions = plan_sessions(plan)
    participants = sorted({s.participant for s in sessions})
    conditions = list(dict.fromkeys(s.condition for s in sessions))
    title = (
        f"{scn['name']}: {len(participants)} participants x {len(conditions)} conditions "
        "(haptic shared control against phantom jams)"
    )
    design = None
    if plan["kind"] in OPEN_ROADS:
        title, design = _open_road_design(study, plan)
    versions = plan["versions"]
    if len(ok):
        versions = read_json(study / "runs" / str(ok["session"].iloc[0]) / "run.json")["versions"]
    digest = hashlib.sha256(scenario_text(plan).encode()).hexdigest()
    return title, [
        f"- **Scenario**: `{scn['name']}`, resolved (its file with every override applied: "
        f"the appendix, whose text has SHA-256 `{digest[:16]}`); overrides: "
        + (", ".join(f"`{o}`" for o in plan["overrides"]) or "none"),
        _seeds_line(plan, design, participants),
        f"- **Build**: hsc-cosim {versions.get('hsc_cosim')} (source digest "
        f"`{versions.get('source_digest')}`), SUMO {versions.get('sumo', '-')}, Python "
        f"{versions.get('python', '-')}, numpy {versions.get('numpy', '-')}",
        *_law_lines(study, ok),
        *_command_lines(study),
        _rerun_line(plan, design, participants),
    ]


def live_lines(study: Path, ok: pd.DataFrame) -> list[str]:
    """Human studies: the pedal link of every analysed drive (timeouts, time without a
    pedal, interventions), so a reader sees what the drives went through."""
    rows = []
    for name in ok["session"]:
        live = read_json(study / "runs" / str(name) / "run.json").get("live") or {}
        lost = live.get("pedal_timeouts") or {}
        if lost.get("count"):
            rows.append(f"`{name}` {lost['count']} ({lost.get('lost_s') or 0:.2f} s)")
    limit = (
        f"a drive ends, incomplete and never analysed, once its pedal is lost for more "
        f"than {PEDAL_LOSS_LIMIT_S:g} s in all"
    )
    if not rows:
        return [f"- **Pedal link**: no pedal timeout in an analysed drive ({limit}).", ""]
    return [
        f"- **Pedal link**: pedal timeouts (time without pedal datagrams) in "
        f"{', '.join(rows)}; {limit}.",
        "",
    ]


def scenario_text(plan: dict) -> str:
    """The resolved scenario as the appendix prints it (and ``scenario.json`` holds)."""
    return json.dumps(plan["scenario"], indent=2, sort_keys=True) + "\n"


def appendix(plan: dict) -> list[str]:
    """The resolved scenario, to rerun the study from the report alone."""
    return ["## Appendix: the resolved scenario", "", "```json", scenario_text(plan) + "```"]
