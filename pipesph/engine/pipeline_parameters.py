"""Top-level pipeline parameters: ``--set`` overrides, ``"= expr"`` values, ``"$name"``
substitution, and the check that every parameter is used by some tool."""
from __future__ import annotations

import difflib
import math
import tomllib
from typing import Any

from .edits import RESERVED_ENTRY_KEYS, did_you_mean
from .errors import PipelineError
from .expressions import ExpressionError, evaluate, is_expression, names_in


def leaf(doc: dict) -> str:
    """The file the user ran (messages about ``--set`` and parameters name it)."""
    return doc.get("leaf") or doc["sources"][-1]


def parse_override(text: str) -> tuple[str, Any]:
    """``'NAME=VALUE'`` -> (name, value); VALUE is read as TOML, else as a plain string."""
    if "=" not in text:
        raise PipelineError(f"--set expects NAME=VALUE, got {text!r}", key="--set")
    name, _, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return name, value


def apply_overrides(doc: dict, overrides: dict[str, Any]) -> None:
    params = doc["parameters"]
    source = leaf(doc)
    for name, value in overrides.items():
        if name not in params:
            raise PipelineError(f"unknown parameter{did_you_mean(name, params)}; this pipeline "
                                f"has: {', '.join(sorted(params))}", file=source,
                                key=f"--set {name}")
        old = params[name]
        if is_expression(old):
            old = parameter_values(doc)[name]
        ok = (type(value) is type(old)) or (isinstance(old, float) and type(value) is int)
        if not ok:
            raise PipelineError(f"expected {type_name(old)} (like the file's {old!r}), got "
                                f"{value!r}", file=source, key=f"--set {name}")
        if isinstance(value, float) and not math.isfinite(value):
            raise PipelineError(f"expected a finite number, got {value!r}", file=source,
                                key=f"--set {name}")
        params[name] = float(value) if isinstance(old, float) else value
        doc.setdefault("value_sources", {})[f"parameters.{name}"] = f"--set {name}"
    doc.setdefault("overrides", {}).update(overrides)


def type_name(value) -> str:
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            list: "a list"}.get(type(value), type(value).__name__)


def parameter_values(doc: dict) -> dict:
    """Top-level parameters with ``"= expr"`` values evaluated (they may use each other)."""
    raw = doc["parameters"]
    source = leaf(doc)
    values: dict = {}
    active: list[str] = []

    def lookup(name):
        if name in values:
            return values[name]
        if name not in raw:
            raise KeyError(name)
        if name in active:
            raise PipelineError(f"parameter expressions refer to each other in a cycle: "
                                f"{' -> '.join(active + [name])}", file=source,
                                key=f"parameters.{name}")
        value = raw[name]
        if is_expression(value):
            active.append(name)
            where = doc.get("value_sources", {}).get(f"parameters.{name}", source)
            try:
                value = evaluate(value, lookup)
            except ExpressionError as exc:
                raise PipelineError(str(exc), file=where, key=f"parameters.{name}") from None
            active.pop()
        values[name] = value
        return value

    for name in raw:
        lookup(name)
    return values


def substitute(value: Any, params: dict, *, file: str, tool: str, key: str) -> Any:
    """Replace ``"$name"`` by the parameter ``name`` and evaluate ``"= expr"`` values."""
    if is_expression(value):
        try:
            return evaluate(value, params.__getitem__)
        except ExpressionError as exc:
            raise PipelineError(str(exc), file=file, tool=tool, key=key) from None
    if isinstance(value, str) and value.startswith("$"):
        name = value[1:]
        if name not in params:
            raise PipelineError(f"refers to unknown parameter '${name}'"
                                f"{did_you_mean(name, params)}", file=file, tool=tool, key=key)
        return params[name]
    if isinstance(value, list):
        return [substitute(v, params, file=file, tool=tool, key=key) for v in value]
    return value


def _names_of(value) -> set[str]:
    if is_expression(value):
        return names_in(value)
    if isinstance(value, str) and value.startswith("$"):
        return {value[1:]}
    if isinstance(value, list):
        return set().union(*(_names_of(v) for v in value)) if value else set()
    return set()


def referenced_parameters(doc: dict) -> set[str]:
    """Parameters some reachable tool entry (enabled or not), the header or a used
    parameter's expression refers to."""
    found: set[str] = set()
    for value in doc["pipeline"].values():
        found |= _names_of(value)
    seen_blocks: set[str] = set()

    def visit(entries):
        for entry in entries:
            for key, value in entry.items():
                if key in RESERVED_ENTRY_KEYS - {"enabled"}:
                    continue
                found.update(_names_of(value))
            if "use" in entry and entry["use"] in doc["blocks"] and entry["use"] not in seen_blocks:
                seen_blocks.add(entry["use"])
                visit(doc["blocks"][entry["use"]])
            visit(entry.get("body", []))

    visit(doc["tools"])
    stack = list(found)
    while stack:  # parameters used by used parameters' expressions
        name = stack.pop()
        for other in _names_of(doc["parameters"].get(name)):
            if other not in found:
                found.add(other)
                stack.append(other)
    return found


def check_unused_parameters(doc: dict) -> list[str]:
    """Raise for a parameter set by the file the user ran (or ``--set``) that nothing uses;
    return warnings for unused parameters set by bases or modifiers."""
    used = referenced_parameters(doc)
    sources = doc.get("value_sources", {})
    warnings = []
    for name in doc["parameters"]:
        if name in used:
            continue
        where = sources.get(f"parameters.{name}", leaf(doc))
        close = difflib.get_close_matches(name, sorted(used), n=2, cutoff=0.75)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        message = f"parameter '{name}' is not used by any tool{hint}"
        if where == leaf(doc) or where.startswith("--set"):
            key = where if where.startswith("--set") else f"parameters.{name}"
            raise PipelineError(message, file=leaf(doc), key=key)
        warnings.append(f"{where}: {message}")
    return warnings
