"""Reference pages generated from the code itself, so the documentation cannot drift from it.

* :func:`scenario_reference` — every scenario key from the pydantic schema (:class:`~forcectl.scenario.Scenario`):
  key path, type with its constraints, default, unit and description. A key's unit is
  ``json_schema_extra={"unit": ...}`` of its ``Field`` when given, otherwise the unit its description
  states in parentheses, e.g. ``"integration step (s)"``.
* :func:`cli_reference` — the help of every ``forcectl`` command and sub-command, from the argparse
  parser of :func:`forcectl.cli.main.build_parser`.
* :func:`robot_file` — a built-in robot's parameter file or URDF, verbatim.

:func:`render` is what the MkDocs hook (``docs/hooks.py``) calls for a marker
``<!-- forcectl:NAME ARG -->`` in a page; an unknown marker is an error, so the build fails.
"""
from __future__ import annotations

import argparse
import os
import re
import types
import typing
from importlib import resources
from typing import Any, Iterator

import yaml

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

__all__ = ["scenario_keys", "scenario_reference", "cli_reference", "robot_file", "robot_keys", "builtin_robots_table", "controllers", "render", "unit_of"]

#: units a description may state in parentheses (the first such group is the key's unit)
_UNIT_RE = re.compile(r"\(((?:1/)?(?:s|m|N|rad|Hz|kg|µm|mm)(?:[·/](?:s|m|N|rad|kg|rad/s))*(?:/s|²|\^2)?)\)")


def unit_of(info: FieldInfo) -> str:
    """The unit of a field: ``json_schema_extra["unit"]``, else the first unit in parentheses of its description."""
    extra = info.json_schema_extra
    if isinstance(extra, dict) and extra.get("unit"):
        return str(extra["unit"])
    m = _UNIT_RE.search(info.description or "")
    return m.group(1) if m else ""


def _constraints(info: FieldInfo) -> str:
    out = []
    lengths: dict[str, int] = {}
    for c in info.metadata:
        for attr, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            v = getattr(c, attr, None)
            if v is not None:
                out.append(f"{sym} {v:g}" if isinstance(v, (int, float)) else f"{sym} {v}")
        for attr in ("min_length", "max_length"):
            v = getattr(c, attr, None)
            if v is not None:
                lengths[attr] = int(v)
    if lengths.get("min_length") is not None and lengths.get("min_length") == lengths.get("max_length"):
        out.append(f"length {lengths['min_length']}")
    else:
        out += [f"{k.replace('_', ' ')} {v}" for k, v in lengths.items()]
    return ", ".join(out)


def _models_in(tp: Any) -> list[type[BaseModel]]:
    """The pydantic models a type annotation can hold (through Optional, Union, Annotated)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _models_in(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(tp) for m in _models_in(a)]
    return []


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is typing.Annotated:
        inner = _type_name(args[0])
        cons = [c for c in args[1:] if hasattr(c, "metadata") or hasattr(c, "min_length")]
        extra = []
        for c in cons:
            for m in getattr(c, "metadata", [c]):
                for attr, word in (("min_length", "min length"), ("max_length", "max length")):
                    v = getattr(m, attr, None)
                    if v is not None:
                        extra.append(f"{word} {v}")
        if extra and "min length" in extra[0] and len(extra) == 2 and extra[0][-1] == extra[1][-1]:
            return f"{inner} of {extra[0].split()[-1]}"
        return inner + (f" ({', '.join(extra)})" if extra else "")
    if origin in (typing.Union, types.UnionType):
        models = _models_in(tp)
        if models and len(models) == len([a for a in args if a is not type(None)]):
            names = [_tag(m) or "section" for m in models]
            return " | ".join(names) + (" | null" if type(None) in args else "")
        return " | ".join(_type_name(a) for a in args)
    if origin is typing.Literal:
        return " | ".join(f'"{a}"' for a in args)
    if origin in (list, tuple):
        return f"list[{', '.join(_type_name(a) for a in args)}]" if args else "list"
    if origin is dict:
        return f"mapping {_type_name(args[0])} → {_type_name(args[1])}" if args else "mapping"
    if isinstance(tp, type):
        if issubclass(tp, BaseModel):
            return "section"
        return {"float": "number", "int": "integer", "str": "string", "bool": "boolean"}.get(tp.__name__, tp.__name__)
    return str(tp)


def _tag(model: type[BaseModel]) -> str | None:
    f = model.model_fields.get("type")
    if f is not None and typing.get_origin(f.annotation) is typing.Literal:
        return str(typing.get_args(f.annotation)[0])
    return None


def _default(info: FieldInfo) -> str:
    if info.default_factory is not None:
        try:
            v = info.default_factory()
        except TypeError:
            return "(computed)"
    elif info.default is PydanticUndefined:
        return "**required**"
    else:
        v = info.default
    if isinstance(v, BaseModel):
        return "(section defaults)"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v).replace("'", '"')


def scenario_keys(model: type[BaseModel] | None = None, prefix: str = "") -> Iterator[tuple[str, str | None, FieldInfo]]:
    """Every key of the schema: ``(dotted key, variant tag or None, FieldInfo)``, depth first.

    A section that is a union of variants (``surface``, ``controller``, ``plant``, ...) yields the keys
    of every variant, tagged with the variant's ``type``.
    """
    if model is None:
        from forcectl.scenario import Scenario

        model = Scenario
    for field, info in model.model_fields.items():
        name = info.alias or field  # the key as written in YAML (e.g. ``class`` for ``class_``)
        key = f"{prefix}{name}"
        yield key, None, info
        models = _models_in(info.annotation)
        for sub in models:
            tag = _tag(sub) if len(models) > 1 or _tag(sub) else None
            for k, t, i in scenario_keys(sub, key + "."):
                yield k, t or tag, i


def _cell(text: str) -> str:
    """Text for a Markdown table cell: no raw HTML (``runs/<name>`` stays text), no column breaks."""
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace("|", "\\|").replace("\n", " ")


def _section_table(model: type[BaseModel], prefix: str) -> list[str]:
    rows = ["| key | type | default | unit | description |", "| --- | --- | --- | --- | --- |"]
    for field, info in model.model_fields.items():
        name = info.alias or field
        cons = _constraints(info)
        tp = _type_name(info.annotation) + (f" ({cons})" if cons else "")
        rows.append(f"| `{prefix}{name}` | {_cell(tp)} | {_cell(_default(info))} | {_cell(unit_of(info))} | "
                    f"{_cell(info.description or '')} |")
    return rows


def scenario_reference() -> str:
    """Markdown: one section per top-level scenario key, one table per (variant of a) section."""
    from forcectl.scenario import Scenario

    out = ["Generated from the schema in `forcectl/scenario.py` (pydantic models); every key a scenario "
           "may hold is listed. Unknown keys are rejected. Units: SI, angles in rad.", "",
           "## Top level", ""]
    out += _section_table(Scenario, "")
    out.append("")

    def walk(model: type[BaseModel], prefix: str, depth: int) -> None:
        for field, info in model.model_fields.items():
            name = info.alias or field
            models = _models_in(info.annotation)
            for sub in models:
                tag = _tag(sub)
                title = f"{prefix}{name}" + (f" (type: {tag})" if tag and (len(models) > 1 or name != "type") else "")
                out.append(f"{'#' * min(depth, 6)} `{title}`")
                out.append("")
                doc = (sub.__doc__ or "").strip()
                if doc and not doc.startswith(("!!!", "Usage docs")) and sub.__module__.startswith("forcectl"):
                    out.append(" ".join(doc.split()))
                    out.append("")
                out.extend(_section_table(sub, f"{prefix}{name}."))
                out.append("")
                walk(sub, f"{prefix}{name}.", depth + 1)

    walk(Scenario, "", 2)
    return "\n".join(out)


def _subparsers(p: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return list(a.choices.items())
    return []


def cli_reference() -> str:
    """Markdown: the ``--help`` of ``forcectl`` and of every sub-command (argparse's own text)."""
    from forcectl.cli.main import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parser = build_parser()
        out = ["Generated from the argparse parser (`forcectl.cli.main.build_parser`): the text of `--help`.", "",
               "## `forcectl`", "", "```text", parser.format_help().rstrip(), "```", ""]

        def walk(p: argparse.ArgumentParser, path: str, depth: int) -> None:
            for name, sp in _subparsers(p):
                full = f"{path} {name}"
                out.extend([f"{'#' * depth} `{full}`", "", "```text", sp.format_help().rstrip(), "```", ""])
                walk(sp, full, depth + 1)

        walk(parser, "forcectl", 2)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


def robot_file(name: str) -> str:
    """A file of the built-in robots folder (``forcectl/robots/NAME``), verbatim in a code block."""
    if "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"robot_file: a file name of forcectl/robots is expected, got {name!r}")
    path = resources.files("forcectl") / "robots" / name
    if not path.is_file():
        raise ValueError(f"robot_file: no file forcectl/robots/{name}")
    lang = {"yaml": "yaml", "urdf": "xml"}.get(name.rsplit(".", 1)[-1], "text")
    return f"```{lang}\n{path.read_text(encoding='utf-8').rstrip()}\n```"


def robot_keys() -> str:
    """The keys of a robot parameter file (:data:`forcectl.model.robot.PARAMETER_KEYS`) as a table."""
    from forcectl.model.robot import PARAMETER_KEYS

    rows = ["| key | meaning and default |", "| --- | --- |"]
    rows += [f"| `{k}` | {_cell(v)} |" for k, v in PARAMETER_KEYS.items()]
    return "\n".join(rows)


_JOINT_KINDS = {"R": "revolute", "P": "prismatic"}


def builtin_robots_table() -> str:
    """The built-in robots: joints (and their kinds), contact frame, where the URDF comes from."""
    from forcectl.model.robot import builtin_robots, load_robot, robot_parameters

    rows = ["| name | joints | contact frame | URDF | torque limits [N·m] |", "| --- | --- | --- | --- | --- |"]
    for name in builtin_robots():
        params, path = robot_parameters(name)
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
        r = load_robot(name)
        kinds = sorted({_JOINT_KINDS.get(j.shortname().removeprefix("JointModel")[:1], j.shortname())
                        for j in r.model.joints[1:]})
        joints = f"{r.n} ({', '.join(kinds)})"
        limits = ", ".join(f"{v:g}" for v in r.torque_limits) if r.torque_limits is not None else "none"
        rows.append(f"| `{name}` | {joints} | `{raw.get('contact_frame', '')}` | `{raw['urdf']}` | {limits} |")
    return "\n".join(rows)


def controllers() -> str:
    """The controllers of the registry (:data:`forcectl.scenario.CONTROLLER_SPECS`) and the variants
    ``forcectl compare`` also runs (:data:`forcectl.scenario.COMPARE_ENTRIES`)."""
    from forcectl.scenario import COMPARE_ENTRIES, CONTROLLER_SPECS, ESTIMATED_FORCE

    rows = ["| `controller.type` / compare entry | what it is |", "| --- | --- |"]
    for entry in COMPARE_ENTRIES:
        base = entry.removesuffix(ESTIMATED_FORCE)
        doc = (CONTROLLER_SPECS[base].__doc__ or "").strip().split("\n")[0]
        if entry != base:
            doc = f"`{base}` with `controller.force_source: estimated`: λ from the momentum observer, no force sensor"
        rows.append(f"| `{entry}` | {_cell(doc)} |")
    return "\n".join(rows)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def render(name: str, arg: str | None = None) -> str:
    """The generated text of a docs marker ``<!-- forcectl:NAME ARG -->``.

    Raises
    ------
    ValueError
        For an unknown marker (the docs build then fails).
    """
    if name == "scenario-reference":
        return scenario_reference()
    if name == "cli-reference":
        return cli_reference()
    if name == "robot-keys":
        return robot_keys()
    if name == "builtin-robots":
        return builtin_robots_table()
    if name == "controllers":
        return controllers()
    if name == "robot-file" and arg:
        return robot_file(arg.strip())
    raise ValueError(f"unknown docs marker forcectl:{name} {arg or ''}".strip())
