"""Reading pipeline files: TOML, ``extend`` chains, edits by tool id, and ``--set`` overrides.

The result is a *resolved document*: a plain dict with ``pipeline`` (header), ``parameters``,
``blocks`` (named reusable tool lists) and ``tools`` (the main list), every tool entry
annotated with the file it came from (key ``_source``). Tool classes are not looked up here.
"""
from __future__ import annotations

import copy
import difflib
import math
import tomllib
from pathlib import Path
from typing import Any

from .errors import PipelineError
from .expressions import ExpressionError, evaluate, is_expression

TOP_LEVEL_KEYS = {"pipeline", "parameters", "blocks", "tools", "edit"}
HEADER_KEYS = {"name", "description", "extend", "dimension", "precision"}
RESERVED_ENTRY_KEYS = {"id", "tool", "use", "body", "enabled", "doc", "_source", "_key_sources"}
EDIT_OPS = ("insert_before", "insert_after", "replace", "remove", "set", "append", "prepend")


def read_toml(path: Path, *, referenced_from: str | None = None, key: str | None = None) -> dict:
    try:
        text = path.read_text()
    except FileNotFoundError:
        if referenced_from:
            raise PipelineError(f"extended file '{path}' does not exist",
                                file=referenced_from, key=key) from None
        raise PipelineError("file does not exist", file=str(path)) from None
    except OSError as exc:
        raise PipelineError(f"cannot read file: {exc.strerror}", file=str(path)) from None
    except UnicodeDecodeError as exc:
        raise PipelineError(f"not a UTF-8 text file ({exc.reason} at byte {exc.start})",
                            file=str(path)) from None
    if text.startswith("\ufeff"):
        text = text[1:]  # a byte-order mark is not TOML, but harmless
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"invalid TOML: {exc}", file=str(path)) from None


def load_document(path: str | Path, overrides: dict[str, str] | None = None) -> dict:
    """Read ``path``, follow ``extend``, apply edits and ``--set`` overrides."""
    doc = _resolve(Path(path), stack=())
    if overrides:
        apply_overrides(doc, overrides)
    return doc


def load_text(text: str, source: str, overrides: dict | None = None) -> dict:
    """Like :func:`load_document` for TOML text; ``extend`` paths are relative to ``source``."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"invalid TOML: {exc}", file=source) from None
    path = Path(source)
    doc = _resolve_raw(raw, path, (path.resolve(),))
    if overrides:
        apply_overrides(doc, overrides)
    return doc


def _resolve(path: Path, stack: tuple[Path, ...]) -> dict:
    real = path.resolve()
    if real in stack:
        chain = " -> ".join(str(p) for p in (*stack, real))
        raise PipelineError(f"'extend' cycle: {chain}", file=str(stack[-1]), key="pipeline.extend")
    raw = read_toml(path, referenced_from=str(stack[-1]) if stack else None,
                    key="pipeline.extend" if stack else None)
    return _resolve_raw(raw, path, (*stack, real))


def _resolve_raw(raw: dict, path: Path, stack: tuple[Path, ...]) -> dict:
    """Resolve one parsed file; ``stack`` ends with this file (for cycle detection)."""
    fname = str(path)
    _check_layout(raw, fname)
    header = dict(raw.get("pipeline", {}))
    base_name = header.pop("extend", None)
    doc = {"pipeline": {}, "parameters": {}, "blocks": {}, "tools": [], "sources": [],
           "value_sources": {}}
    if base_name is not None:
        names = [base_name] if isinstance(base_name, str) else base_name
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise PipelineError(f"expected a file name or a list of file names, got {base_name!r}",
                                file=fname, key="pipeline.extend")
        for name in names:  # later bases override earlier ones
            _merge(doc, _resolve(path.parent / name, stack))
    doc["pipeline"].update(header)
    doc["parameters"].update(raw.get("parameters", {}))
    doc["value_sources"].update({f"parameters.{k}": fname for k in raw.get("parameters", {})})
    doc["value_sources"].update({f"pipeline.{k}": fname for k in header})
    for name, entries in raw.get("blocks", {}).items():
        doc["blocks"][name] = _annotate(entries, fname, f"blocks.{name}")
    if "tools" in raw:
        doc["tools"] = _annotate(raw["tools"], fname, "tools")
    _check_unique(doc, fname, "tools")
    for k, edit in enumerate(raw.get("edit", [])):
        _apply_edit(doc, edit, fname, f"edit[{k}]")
    doc["sources"].append(fname)
    return doc


def _merge(doc: dict, base: dict) -> None:
    doc["value_sources"].update(base.get("value_sources", {}))
    doc["pipeline"].update(base["pipeline"])
    doc["parameters"].update(base["parameters"])
    doc["blocks"].update(base["blocks"])
    if base["tools"]:
        doc["tools"] = base["tools"]
    doc["sources"].extend(s for s in base["sources"] if s not in doc["sources"])


def _check_layout(raw: dict, fname: str) -> None:
    for key in raw:
        if key not in TOP_LEVEL_KEYS:
            raise PipelineError(f"unknown top-level table; expected one of "
                                f"{', '.join(sorted(TOP_LEVEL_KEYS))}{_did_you_mean(key, TOP_LEVEL_KEYS)}",
                                file=fname, key=key)
    header = raw.get("pipeline", {})
    if not isinstance(header, dict):
        raise PipelineError("expected a table", file=fname, key="pipeline")
    for key, value in header.items():
        if key not in HEADER_KEYS:
            raise PipelineError(f"unknown key; expected one of {', '.join(sorted(HEADER_KEYS))}"
                                f"{_did_you_mean(key, HEADER_KEYS)}", file=fname,
                                key=f"pipeline.{key}")
        if key in ("name", "description") and not isinstance(value, str):
            raise PipelineError(f"expected a string, got {value!r}", file=fname,
                                key=f"pipeline.{key}")
        if key == "name" and (not value or "/" in value or "\\" in value or value in (".", "..")):
            raise PipelineError(f"expected a plain name (used as runs/<name>), got {value!r}",
                                file=fname, key="pipeline.name")
    if not isinstance(raw.get("parameters", {}), dict):
        raise PipelineError("expected a table of name = value", file=fname, key="parameters")
    for name, value in raw.get("parameters", {}).items():
        if isinstance(value, (dict, list)) and not (isinstance(value, list) and
                                                     all(isinstance(v, (str, int, float)) for v in value)):
            raise PipelineError("expected a number, string, boolean or a list of them",
                                file=fname, key=f"parameters.{name}")
    if not isinstance(raw.get("blocks", {}), dict):
        raise PipelineError("expected tables of tool lists ([[blocks.NAME]])", file=fname,
                            key="blocks")
    if not isinstance(raw.get("tools", []), list):
        raise PipelineError("expected an array of tables ([[tools]])", file=fname, key="tools")
    if not isinstance(raw.get("edit", []), list):
        raise PipelineError("expected an array of tables ([[edit]])", file=fname, key="edit")


def _annotate(entries: Any, fname: str, where: str) -> list[dict]:
    if not isinstance(entries, list):
        raise PipelineError("expected an array of tool tables", file=fname, key=where)
    out = []
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise PipelineError("expected a tool table", file=fname, key=f"{where}[{k}]")
        entry = dict(entry)
        tid = entry.get("id")
        if not isinstance(tid, str) or not tid:
            raise PipelineError("every tool needs an 'id' (a non-empty string)", file=fname,
                                key=f"{where}[{k}].id")
        if "." in tid:
            raise PipelineError("ids may not contain '.' (it joins the ids of nested uses)",
                                file=fname, tool=tid, key="id")
        if ("tool" in entry) == ("use" in entry):
            raise PipelineError("expected exactly one of 'tool' (a tool name) or 'use' "
                                "(a block name)", file=fname, tool=tid, key="tool")
        if "body" in entry:
            entry["body"] = _annotate(entry["body"], fname, f"{where}[{k}].body")
        entry["_source"] = fname
        out.append(entry)
    return out


# --- edits -----------------------------------------------------------------------------------

def iter_lists(doc: dict):
    """Yield every tool list of the document (main list, blocks, bodies), depth first."""
    stack = [doc["tools"], *doc["blocks"].values()]
    while stack:
        lst = stack.pop()
        yield lst
        for entry in lst:
            if "body" in entry:
                stack.append(entry["body"])


def all_ids(doc: dict) -> list[str]:
    return [e["id"] for lst in iter_lists(doc) for e in lst]


def _find(doc: dict, target: str):
    for lst in iter_lists(doc):
        for k, entry in enumerate(lst):
            if entry["id"] == target:
                return lst, k
    return None, None


def _apply_edit(doc: dict, edit: Any, fname: str, where: str) -> None:
    if not isinstance(edit, dict):
        raise PipelineError("expected a table", file=fname, key=where)
    op, target = edit.get("op"), edit.get("target")
    if op not in EDIT_OPS:
        raise PipelineError(f"expected 'op' to be one of {', '.join(EDIT_OPS)}, got {op!r}",
                            file=fname, key=f"{where}.op")
    if not isinstance(target, str):
        raise PipelineError("expected 'target' (a tool id or block name)", file=fname,
                            key=f"{where}.target")
    allowed = {"op", "target"} | ({"params"} if op == "set" else set()) | \
        ({"tools"} if op not in ("remove", "set") else set())
    for key in edit:
        if key not in allowed:
            raise PipelineError(f"unexpected key for op '{op}'; expected {', '.join(sorted(allowed))}",
                                file=fname, key=f"{where}.{key}")
    new = _annotate(edit.get("tools", []), fname, f"{where}.tools") \
        if op not in ("remove", "set") else []
    if op not in ("remove", "set") and not new:
        raise PipelineError(f"op '{op}' needs a non-empty 'tools' list ([[{where.split('[')[0]}.tools]])",
                            file=fname, key=f"{where}.tools")
    if op in ("append", "prepend") and target in doc["blocks"]:
        lst = doc["blocks"][target]
        lst[len(lst) if op == "append" else 0:len(lst) if op == "append" else 0] = new
        _check_unique(doc, fname, where)
        return
    lst, k = _find(doc, target)
    if lst is None:
        known = all_ids(doc) + list(doc["blocks"])
        raise PipelineError(f"no tool or block with id {target!r}{_did_you_mean(target, known)}",
                            file=fname, key=f"{where}.target")
    if op == "remove":
        del lst[k]
    elif op == "replace":
        lst[k:k + 1] = new
    elif op == "insert_before":
        lst[k:k] = new
    elif op == "insert_after":
        lst[k + 1:k + 1] = new
    elif op == "set":
        params = edit.get("params")
        if not isinstance(params, dict):
            raise PipelineError("expected 'params', a table of parameter = value", file=fname,
                                key=f"{where}.params")
        for key in params:
            if key in RESERVED_ENTRY_KEYS:
                raise PipelineError(f"'{key}' cannot be set by an edit", file=fname,
                                    key=f"{where}.params.{key}")
        entry = {**lst[k], **copy.deepcopy(params)}
        entry["_key_sources"] = {**lst[k].get("_key_sources", {}), **{key: fname for key in params}}
        lst[k] = entry
    else:  # append / prepend to a tool's body
        entry = lst[k]
        body = entry.setdefault("body", [])
        body[len(body) if op == "append" else 0:len(body) if op == "append" else 0] = new
    _check_unique(doc, fname, where)


def _check_unique(doc: dict, fname: str, where: str) -> None:
    seen = set()
    for tid in all_ids(doc):
        if tid in seen:
            what = "after this edit" if where.startswith("edit") else "(ids must be unique over all tool lists and blocks)"
            raise PipelineError(f"duplicate tool id {tid!r} {what}", file=fname, key=where)
        seen.add(tid)


# --- parameters ----------------------------------------------------------------------------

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
    source = doc["sources"][-1]
    for name, value in overrides.items():
        if name not in params:
            raise PipelineError(f"unknown parameter{_did_you_mean(name, params)}; this pipeline "
                                f"has: {', '.join(sorted(params))}", file=source,
                                key=f"--set {name}")
        old = params[name]
        if is_expression(old):
            old = parameter_values(doc)[name]
        ok = (type(value) is type(old)) or (isinstance(old, float) and type(value) is int)
        if not ok:
            raise PipelineError(f"expected {_type_name(old)} (like the file's {old!r}), got "
                                f"{value!r}", file=source, key=f"--set {name}")
        if isinstance(value, float) and not math.isfinite(value):
            raise PipelineError(f"expected a finite number, got {value!r}", file=source,
                                key=f"--set {name}")
        params[name] = float(value) if isinstance(old, float) else value
        doc.setdefault("value_sources", {})[f"parameters.{name}"] = f"--set {name}"
    doc.setdefault("overrides", {}).update(overrides)


def _type_name(value) -> str:
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            list: "a list"}.get(type(value), type(value).__name__)


def _did_you_mean(name: str, known) -> str:
    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=2, cutoff=0.5)
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


def parameter_values(doc: dict) -> dict:
    """Top-level parameters with ``"= expr"`` values evaluated (they may use each other)."""
    raw = doc["parameters"]
    source = doc["sources"][-1]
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
            try:
                value = evaluate(value, lookup)
            except ExpressionError as exc:
                raise PipelineError(str(exc), file=source, key=f"parameters.{name}") from None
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
                                f"{_did_you_mean(name, params)}", file=file, tool=tool, key=key)
        return params[name]
    if isinstance(value, list):
        return [substitute(v, params, file=file, tool=tool, key=key) for v in value]
    return value


def resolved_document(doc: dict) -> dict:
    """The document as a self-contained pipeline (no ``extend``, no edits, no annotations)."""
    def clean(entries):
        out = []
        for entry in entries:
            e = {k: v for k, v in entry.items() if k not in ("_source", "_key_sources")}
            if "body" in e:
                e["body"] = clean(e["body"])
            out.append(e)
        return out

    return {
        "pipeline": dict(doc["pipeline"]),
        "parameters": dict(doc["parameters"]),
        "blocks": {k: clean(v) for k, v in doc["blocks"].items()},
        "tools": clean(doc["tools"]),
    }
