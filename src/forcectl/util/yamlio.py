"""Strict YAML reading for scenarios and robot files.

:func:`load` is ``yaml.safe_load`` that refuses a key given twice in one mapping (PyYAML keeps the
last one silently) and names both lines; :func:`read_text` reads a file as UTF-8 text and turns
an unreadable or binary file into a clear error naming it. Both raise the error class the caller
passes (:class:`~forcectl.errors.ScenarioError` for scenarios, :class:`~forcectl.errors.ModelError`
for robot files).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Callable

import yaml

__all__ = ["load", "read_text", "DuplicateKeyError"]


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping key given twice."""


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader whose mappings reject duplicated keys."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    seen: dict[Any, yaml.Node] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            continue  # the base constructor reports an unhashable key
        if key in seen:
            first = seen[key].start_mark.line + 1
            raise DuplicateKeyError(None, None, f"key {key!r} given twice: on line {first} and on line "
                                                f"{key_node.start_mark.line + 1}", key_node.start_mark)
        seen[key] = key_node
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# YAML 1.1 (PyYAML) reads 1e-3 and 2E5 as strings; YAML 1.2 and every user read them as numbers
_StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float",
                                    re.compile(r"^[-+]?[0-9][0-9_]*(\.[0-9_]*)?[eE][-+]?[0-9]+$"),
                                    list("-+0123456789"))


def load(text: str, source: str, error: Callable[[str], Exception]) -> Any:
    """Parse YAML ``text``; a syntax error or a duplicated key raises ``error(message)`` naming ``source``."""
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)
    except DuplicateKeyError as exc:
        raise error(f"{source}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise error(f"{source}: not valid YAML: {exc}") from None
    except (ValueError, TypeError, RecursionError) as exc:  # e.g. a timestamp PyYAML cannot build
        raise error(f"{source}: not valid YAML: {exc}") from None


def read_text(path: str | Path, what: str, error: Callable[[str], Exception]) -> str:
    """The UTF-8 text of ``path``; an unreadable, binary or non-UTF-8 file raises ``error(message)``."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise error(f"{p}: is a folder, not a {what} file") from None
    except OSError as exc:
        raise error(f"cannot read the {what} file {p}: {exc.strerror or exc}") from None
    if b"\x00" in data:
        raise error(f"{p}: not a {what} file (binary content)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not a {what} file (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
