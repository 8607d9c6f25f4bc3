"""Reading a scenario: strict YAML, ``--set`` overrides, a SUMO configuration
where a scenario goes, and one-line errors that name the key and its source."""

from __future__ import annotations

import copy
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

# pydantic looks for plugins in every installed distribution's entry points (importlib.
# metadata, 30 ms of each start here); the scenarios use none
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "1")
from pydantic import ValidationError

from hsc_cosim.scenario.kinds import KINDS, AnyScenario
from hsc_cosim.scenario.open_road import EquippedConfig
from hsc_cosim.scenario.schema import MAX_FILE_BYTES, ScenarioError


@dataclass(frozen=True)
class Override:
    """A value set on the command line: dotted ``key``, ``value`` and its ``source``.

    ``source`` (a flag, e.g. ``--duration``) is what an error message names instead of
    the scenario file.
    """

    key: str
    value: object
    source: str

    def __str__(self) -> str:
        return f"{self.key}={json.dumps(self.value)}"


Settings = Mapping[str, object] | Sequence[Override]
"""Scenario keys as ``--set`` takes them, ``{"traffic.tau_s": 1.2}``, or
:class:`~hsc_cosim.scenario.load.Override` s (which name their source, as the command
line's flags do)."""


def settings_overrides(settings: Settings | None, **keys: object) -> tuple[Override, ...]:
    """``settings`` and then ``keys`` as overrides, checked (one-line
    :class:`~hsc_cosim.scenario.schema.ScenarioError` naming what is wrong)."""
    extra = tuple(Override(k, v, k) for k, v in keys.items())
    if isinstance(settings, tuple | list) and all(isinstance(x, Override) for x in settings):
        return (*settings, *extra)
    if settings is not None and not isinstance(settings, Mapping):
        raise ScenarioError(
            "settings: a mapping of scenario keys to values, e.g. "
            f"{{'traffic.tau_s': 1.2}}, not {type(settings).__name__}"
        )
    bad = next((k for k in settings or {} if not isinstance(k, str)), None)
    if bad is not None:
        raise ScenarioError(f"settings: the keys are dotted names, not {bad!r}")
    return (*(Override(k, v, f"settings[{k!r}]") for k, v in (settings or {}).items()), *extra)


def with_law(settings: Settings | None, target: str) -> tuple[Override, ...]:
    """``settings`` (checked) with the controller made the plugin law ``target``."""
    return (
        *settings_overrides(settings),
        Override("controller.kind", "plugin", "law"),
        Override("controller.target", target, "law"),
    )


IGNORED_BY_SUMO = {
    "sigma": "not a key: SUMO's IDM and EIDM ignore sigma (measured: identical trajectories at "
    "sigma 0 and 0.5 on the ring and the highway); EIDM's own driver errors are "
    "traffic.eidm_params (sigmaleader, sigmagap, sigmaerror)",
}
"""Keys that once existed and did nothing: their refusal says why."""


KEY_PATTERN = r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*"


def parse_set(text: str) -> Override:
    """``KEY=VALUE`` of ``--set``: a dotted key and a YAML value (``0.3``, ``true``, ``[1, 2]``)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(KEY_PATTERN, key):
        raise ScenarioError(f"--set {text}: expected KEY=VALUE with a dotted key, e.g. seed=3")
    try:
        value = _load_yaml(raw) if raw.strip() else None
    except (yaml.YAMLError, RecursionError):
        raise ScenarioError(f"--set {key}: {raw!r} is not a YAML value") from None
    if value is None:
        raise ScenarioError(f"--set {key}: no value")
    if key == "kind":
        raise ScenarioError(
            "--set kind: the kind of a scenario is its file's (ring, highway, sumocfg)"
        )
    return Override(key, value, f"--set {key}")


class _StrictLoader(yaml.SafeLoader):
    """Safe YAML without duplicate keys and without anchors or aliases."""

    def compose_node(self, parent, index):  # type: ignore[no-untyped-def]
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "anchors and aliases are not supported", event.start_mark
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):  # type: ignore[no-untyped-def]
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} is not a name", key_node.start_mark
                )
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


# YAML 1.2 floats without a dot (1e15, 2E-3), which PyYAML's YAML 1.1 reads as strings
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?([0-9][0-9_]*(\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _load_yaml(text: str) -> object:
    return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass


def _read_yaml(path: Path) -> dict:
    """The top-level mapping of a scenario file; one-line :class:`ScenarioError` if bad."""
    try:
        if not path.exists():
            raise FileNotFoundError(path)
        if not path.is_file():  # a directory, a FIFO, a device: never read (it may not end)
            raise ScenarioError(f"{path}: not a regular file")
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise ScenarioError(f"{path}: larger than {MAX_FILE_BYTES} bytes")
        data = _load_yaml(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read ({getattr(err, 'strerror', err)})") from None
    except RecursionError:
        raise ScenarioError(f"{path}: nested too deeply") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(err, "problem", None)
        raise ScenarioError(
            f"{path}: not valid YAML{where}" + (f": {problem}" if problem else "")
        ) from None
    if data is None:
        raise ScenarioError(f"{path}: empty scenario file (write {{}} for all defaults)")
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: the top level must be a mapping of keys")
    return data


def _apply(data: dict, ov: Override, defaults: dict | None = None) -> None:
    """Set ``ov.key`` (dotted) in the nested mapping ``data``.

    A section the file leaves out starts as its default (``defaults``, the model's), so
    a key into it changes that one value: ``population.reaction_time_s.center=1.3`` keeps
    the distribution's other fields.
    """
    *parents, leaf = ov.key.split(".")
    node, default = data, defaults
    for i, part in enumerate(parents):
        default = default.get(part) if isinstance(default, dict) else None
        child = node.setdefault(part, copy.deepcopy(default) if isinstance(default, dict) else {})
        if not isinstance(child, dict):
            where = ".".join(parents[: i + 1])
            raise ScenarioError(f"{ov.source}: {where} is a value, not a section")
        node = child
    node[leaf] = ov.value


def set_key(data: dict, key: str, value: object) -> None:
    """Set dotted ``key`` of a complete scenario mapping (a study's grid value); on a
    configuration's network a sub-step derived from the step follows a new step."""
    old_step = data.get("step_length_s")
    _apply(data, Override(key, value, f"--grid {key}"))
    if key != "step_length_s" or data.get("kind") != "sumocfg":
        return
    derived = _is_step(old_step) and data.get("substep_s") == derived_substep_s(old_step)
    if derived and _is_step(value):
        data["substep_s"] = derived_substep_s(value)


def _is_step(value: object) -> bool:
    return isinstance(value, float | int) and not isinstance(value, bool) and 0 < value <= 1


def derived_substep_s(step_s: float) -> float:
    """The co-simulation sub-step of a configuration's step: about 0.02 s, dividing it."""
    return step_s / math.ceil(step_s / 0.02 - 1e-9)


def model_defaults(data: dict) -> dict:
    """The default scenario (JSON) of ``data``'s kind (every key with its default)."""
    kind = str(data.get("kind", "ring"))
    model = KINDS[kind].model if kind in KINDS else None
    required = {"sumocfg": ""} if kind == "sumocfg" else {}  # a key without a default
    return model(**required).model_dump(mode="json") if model is not None else {}


def _one_line(err: ValidationError, source: str, overrides: tuple[Override, ...]) -> str:
    """The first error as ``SOURCE: KEY: MESSAGE``, SOURCE the flag that set KEY, if any."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = IGNORED_BY_SUMO.get(
            str(first["loc"][-1]), "not a key of this scenario (see the scenario reference)"
        )
    if not loc:  # a model-level check names its key at the start of the message
        m = re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg)
        loc, msg = (m.group(1), m.group(2)) if m else ("scenario", msg)
    extra = f" (+{err.error_count() - 1} more)" if err.error_count() > 1 else ""
    for ov in reversed(overrides):
        if loc == ov.key or loc.startswith(ov.key + ".") or ov.key.startswith(loc + "."):
            return f"{ov.source}: {msg}{extra}"
    return f"{source}: {loc}: {msg}{extra}"


def validate_scenario(
    data: dict, source: str = "scenario", overrides: tuple[Override, ...] = ()
) -> AnyScenario:
    """Validate a mapping (its ``kind`` picks the model), strictly, as JSON would be.

    Raises a one-line :class:`ScenarioError` naming ``source`` or the override's flag.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: the top level must be a mapping of keys")
    kind = data.get("kind", "ring")
    model = KINDS[kind].model if isinstance(kind, str) and kind in KINDS else None
    if model is None:
        raise ScenarioError(f"{source}: kind: must be one of {', '.join(KINDS)}")
    try:
        text = json.dumps(data, allow_nan=True, default=str)
        return model.model_validate_json(text)
    except ValidationError as err:
        raise ScenarioError(_one_line(err, source, overrides)) from None
    except (RecursionError, ValueError) as err:
        raise ScenarioError(f"{source}: cannot be read as a scenario ({err})") from None


def load_scenario(path: str | Path, *overrides: Override, **keys: object) -> AnyScenario:
    """Read a YAML scenario file (``kind: ring``, the default, ``highway`` or
    ``sumocfg``), or a SUMO configuration (``.sumocfg``: a ``sumocfg`` scenario with the
    defaults).

    ``overrides`` (from the command line) and ``keys`` (top-level keys; None is
    ignored) replace values of the file before validation.
    """
    path = Path(path)
    if is_sumocfg(path):
        data: dict = {"kind": "sumocfg", "sumocfg": path.name}
    else:
        data = _read_yaml(path)
    extra = tuple(Override(k, v, k) for k, v in keys.items() if v is not None)
    ovs = (*extra, *overrides)
    if ovs:  # the file is valid on its own: a flag never hides a bad value in it
        alone = copy.deepcopy(data)
        # a configuration's options and the defaults are no value of the file: the flags
        # that set the keys the file leaves out apply (a trucks-only cfg and
        # --set equipped.classes=[truck], a 2 s step and --set step_length_s=0.5)
        outer = tuple(ov for ov in ovs if data.get("kind") == "sumocfg" and not _sets(data, ov.key))
        alone_defaults = model_defaults(alone)
        for ov in outer:
            _apply(alone, ov, alone_defaults)
        validate_scenario(_from_sumocfg(alone, path), str(path), outer)
    defaults = model_defaults(data)
    for ov in ovs:
        _apply(data, ov, defaults)
    return validate_scenario(_from_sumocfg(data, path), str(path), ovs)


def is_sumocfg(path: Path) -> bool:
    """Whether ``path`` is read as a SUMO configuration: named ``.sumocfg`` (any case), or
    a regular file whose text starts as XML (SUMO takes any name; YAML never starts
    with ``<``)."""
    if path.suffix.lower() == ".sumocfg":
        return True
    try:
        if not path.is_file():
            return False
        with open(path, "rb") as f:
            head = f.read(64).lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError:
        return False
    return head.startswith(b"<")


def _sets(data: dict, key: str) -> bool:
    """Whether the mapping ``data`` sets dotted ``key`` (or a section above it)."""
    node: object = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
        if not isinstance(node, dict):
            return True
    return True


def _from_sumocfg(data: dict, path: Path) -> dict:
    """A ``sumocfg`` scenario's configuration path made absolute (relative to the scenario
    file ``path``) and its SUMO options as the defaults of the keys the scenario leaves
    out: ``step_length_s`` (and a ``substep_s`` that divides it), ``begin_s``,
    ``duration_s`` (end minus begin) and ``seed``."""
    from hsc_cosim.scenario.sumo_files import SumocfgError
    from hsc_cosim.scenario.sumocfg import check_equipped, check_route, read_sumocfg

    if data.get("kind") != "sumocfg" or not isinstance(data.get("sumocfg"), str):
        return data
    where = "" if is_sumocfg(path) else f"{path}: sumocfg: "
    try:
        cfg = read_sumocfg(path.parent / data["sumocfg"])
        data["sumocfg"] = str(cfg.path)
        step, begin, end = cfg.number("step-length"), cfg.number("begin"), cfg.number("end")
        seed = cfg.number("seed")
        if end is not None and end < 0:  # SUMO's -1: until every vehicle has left
            end = None
        eq, metrics = data.get("equipped", {}), data.get("metrics", {})
        if isinstance(eq, dict) and isinstance(metrics, dict):
            d = EquippedConfig()
            types, classes = eq.get("types", d.types), eq.get("classes", d.classes)
            if all(isinstance(x, list | tuple) for x in (types, classes)):
                check_equipped(cfg, [str(t) for t in types], [str(c) for c in classes])
            if isinstance(metrics.get("route"), list | tuple):
                check_route(cfg, [str(e) for e in metrics["route"]])
    except SumocfgError as err:
        raise ScenarioError(f"{where}{err}") from None
    data.setdefault("step_length_s", 1.0 if step is None else step)  # SUMO's default: 1 s
    step = data["step_length_s"]
    if "substep_s" not in data and _is_step(step):
        data["substep_s"] = derived_substep_s(step)  # about 0.02 s, dividing
    data.setdefault("begin_s", 0.0 if begin is None else begin)
    if end is not None:
        data.setdefault("duration_s", end - data["begin_s"])
    if seed is not None and seed == int(seed):
        data.setdefault("seed", int(seed))
    return data
