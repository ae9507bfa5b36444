"""Reading pipeline files and composing them: bases (``extend``), modifiers, ``--set``.

A pipeline file may ``extend`` bases (files or ``MODULE:PATH`` references) and list
``modifiers``. Composition, in this order:

1. **Bases.** The ``extend`` graph is linearised depth first, each file once (a file that two
   bases extend, like ``pipesph:common/wcsph.toml``, is merged once, before both). Each file
   then applies, in order, its header, parameters, blocks, main tool list and edits to the
   document built so far. A file may override what its own ancestors set; two files that are
   not ancestors of each other may not set the same parameter, block or tool list (an error
   naming both, unless a file extending both sets it too): nothing is dropped silently.
2. **Modifiers** (the header's ``modifiers`` of every file, then ``--with``), in order, each
   once. A modifier holds only ``[parameters]`` (defaults for its own, or new values for the
   bases') and ``[[edit]]``s, so it composes with any case and scheme. Parameters set in the
   file the user ran, or in a file that lists the modifier in its own header, win over the
   modifier's (a case that asks for a modifier sets that modifier's parameters); two
   modifiers setting one parameter differently is an error. An edit whose target is missing names the modifier file and the id.
3. ``--set NAME=VALUE`` overrides, type-checked against the value they replace.

The result is a *resolved document*: a plain dict with ``pipeline`` (header), ``parameters``,
``blocks`` (named reusable tool lists) and ``tools`` (the main list; ``name`` and
``description`` are the run file's own, never inherited), every tool entry
annotated with the file it came from (key ``_source``), plus bookkeeping: ``sources`` (the
files in the order applied), ``leaf`` (the file run), ``modifiers``, ``value_sources`` (which
file set each value) and ``overridden`` (what a later file replaced). Tool classes are not
looked up here.
"""
from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .edits import (
    RESERVED_ENTRY_KEYS,
    all_ids,
    annotate,
    apply_edit,
    check_unique,
    did_you_mean,
    iter_lists,
)
from .errors import PipelineError
from .pipeline_parameters import apply_overrides, parameter_values, parse_override, substitute
from .references import Source, close_matches, source_of

TOP_LEVEL_KEYS = {"pipeline", "parameters", "blocks", "tools", "edit"}
HEADER_KEYS = {"name", "description", "extend", "modifiers", "dimension", "precision",
               "skip_unused_terms", "rebalance_above"}
MODIFIER_KEYS = {"pipeline", "parameters", "edit"}
MODIFIER_HEADER_KEYS = {"description"}

__all__ = ["load_document", "load_text", "read_toml", "resolved_document", "iter_lists",
           "all_ids", "parse_override", "apply_overrides", "parameter_values", "substitute",
           "RESERVED_ENTRY_KEYS", "HEADER_KEYS", "TOP_LEVEL_KEYS"]


@dataclass
class Layer:
    """One file of a composition, parsed, with the files it extends."""

    source: Source
    raw: dict
    bases: list[Layer] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.source.display

    def ancestors(self) -> set[str]:
        out: set[str] = set()
        for base in self.bases:
            out.add(base.name)
            out |= base.ancestors()
        return out


def read_toml(path: Path, *, referenced_from: str | None = None, key: str | None = None,
              display: str | None = None) -> dict:
    shown = display or str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        close = close_matches(shown)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        if referenced_from:
            raise PipelineError(f"file '{shown}' does not exist{hint}", file=referenced_from,
                                key=key) from None
        raise PipelineError(f"file does not exist{hint}", file=shown) from None
    except IsADirectoryError:
        raise PipelineError("expected a pipeline file, got a folder", file=shown) from None
    except OSError as exc:
        raise PipelineError(f"cannot read file: {exc.strerror}", file=shown) from None
    except UnicodeDecodeError as exc:
        raise PipelineError(f"not a UTF-8 text file ({exc.reason} at byte {exc.start})",
                            file=shown) from None
    return parse_text(text, shown)


def parse_text(text: str, shown: str) -> dict:
    if text.startswith("\ufeff"):
        text = text[1:]  # a byte-order mark is not TOML, but harmless
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"invalid TOML: {exc}", file=shown) from None


def load_document(path: str | Path, overrides: dict[str, Any] | None = None,
                  modifiers: list[str] | tuple[str, ...] = ()) -> dict:
    """Read ``path`` (a file or ``MODULE:PATH``), compose its bases and modifiers (plus
    ``modifiers``, as ``--with`` gives them), apply ``--set`` overrides."""
    try:
        source = source_of(path)
    except PipelineError as exc:
        raise PipelineError(exc.detail, file=str(path)) from None
    raw = read_toml(source.path, display=source.display)
    return _compose(source, raw, overrides, modifiers)


def load_text(text: str, source: str, overrides: dict | None = None,
              modifiers: list[str] | tuple[str, ...] = (), check_unused: bool = True) -> dict:
    """Like :func:`load_document` for TOML text; relative paths are relative to ``source``.
    ``check_unused=False`` accepts parameters no tool uses (a saved, resolved pipeline)."""
    src = Source(Path(source), str(source))
    return _compose(src, parse_text(text, str(source)), overrides, modifiers, check_unused)


def _compose(source: Source, raw: dict, overrides, modifiers, check_unused=True) -> dict:
    top = _layer(source, raw, stack=())
    order = _linearise(top)
    doc = {"pipeline": {}, "parameters": {}, "blocks": {}, "tools": [], "sources": [],
           "value_sources": {}, "leaf": top.name, "modifiers": [], "overridden": [],
           "setters": {}, "layers": {}}
    for layer in order:
        _apply_base(doc, layer)
    _check_conflicts(doc, order)
    for mod, listers in _modifier_list(order, modifiers, top):
        _apply_modifier(doc, mod, top, listers)
    if overrides:
        apply_overrides(doc, overrides)
    doc["check_unused"] = check_unused
    del doc["setters"], doc["layers"]
    return doc


# --- bases -----------------------------------------------------------------------------------

def _layer(source: Source, raw: dict, stack: tuple[str, ...]) -> Layer:
    if source.key in stack:
        raise PipelineError(f"'extend' cycle: {' -> '.join((*stack, source.key))}",
                            file=source.display, key="pipeline.extend")
    _check_layout(raw, source.display)
    layer = Layer(source, raw)
    names = raw.get("pipeline", {}).get("extend")
    if names is None:
        return layer
    names = [names] if isinstance(names, str) else names
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise PipelineError(f"expected a file name or a list of file names, got {names!r}",
                            file=source.display, key="pipeline.extend")
    for name in names:
        base = _child(source, name, "pipeline.extend")
        base_raw = read_toml(base.path, referenced_from=source.display, key="pipeline.extend",
                             display=base.display)
        layer.bases.append(_layer(base, base_raw, (*stack, source.key)))
    return layer


def _child(source: Source, name: str, key: str) -> Source:
    try:
        return source.relative(name)
    except PipelineError as exc:
        raise PipelineError(exc.detail, file=source.display, key=key) from None


def _linearise(top: Layer) -> list[Layer]:
    """Depth first, bases before the file, each file once (at its first place)."""
    seen: set[str] = set()
    order: list[Layer] = []

    def visit(layer):
        for base in layer.bases:
            visit(base)
        if layer.source.key not in seen:
            seen.add(layer.source.key)
            order.append(layer)

    visit(top)
    return order


def _set(doc: dict, key: str, layer_name: str, kind: str = "set") -> None:
    doc["setters"].setdefault(key, []).append((layer_name, kind))


def _apply_base(doc: dict, layer: Layer) -> None:
    raw, fname = layer.raw, layer.name
    doc["layers"][fname] = layer
    own = ("extend", "modifiers") if fname == doc["leaf"] else ("extend", "modifiers", "name",
                                                                  "description")
    header = {k: v for k, v in raw.get("pipeline", {}).items() if k not in own}
    for key, value in header.items():
        _set(doc, f"pipeline.{key}", fname)
        doc["pipeline"][key] = value
        doc["value_sources"][f"pipeline.{key}"] = fname
    for name, value in raw.get("parameters", {}).items():
        _set(doc, f"parameters.{name}", fname)
        doc["parameters"][name] = value
        doc["value_sources"][f"parameters.{name}"] = fname
    for name, entries in raw.get("blocks", {}).items():
        _set(doc, f"blocks.{name}", fname)
        doc["blocks"][name] = annotate(entries, fname, f"blocks.{name}")
    if "tools" in raw:
        _set(doc, "tools", fname)
        doc["tools"] = annotate(raw["tools"], fname, "tools")
    check_unique(doc, fname, "tools")
    for k, edit in enumerate(raw.get("edit", [])):
        owner = apply_edit(doc, edit, fname, f"edit[{k}]")
        _set(doc, "tools" if owner == "tools" else f"blocks.{owner}", fname, "edit")
    doc["sources"].append(fname)


def _check_conflicts(doc: dict, order: list[Layer]) -> None:
    """A file that sets a key (a parameter, a block, the tool list) replaces what earlier files
    set or edited there: allowed when it extends them (an override, listed in ``overridden``)
    or when a later file extending both sets the key again; else an error naming both.
    Edits never conflict: they apply to what is there."""
    layers = doc["layers"]
    for key, events in doc["setters"].items():
        for i, (final, kind) in enumerate(events):
            if kind != "set":
                continue
            ancestors = layers[final].ancestors()
            for other, _ in events[:i]:
                if other == final:
                    continue
                if other in ancestors:
                    doc["overridden"].append((key, other, final))
                    continue
                later = [name for name, k in events[i + 1:] if k == "set"]
                if any({other, final} <= layers[name].ancestors() for name in later):
                    continue
                raise PipelineError(
                    f"sets '{key}', which '{other}' also sets or edits; neither file extends "
                    f"the other, so one would silently replace the other (set it in a file "
                    f"that extends both, or move it to a modifier)", file=final, key=key)


def _check_layout(raw: dict, fname: str) -> None:
    for key in raw:
        if key not in TOP_LEVEL_KEYS:
            raise PipelineError(f"unknown top-level table; expected one of "
                                f"{', '.join(sorted(TOP_LEVEL_KEYS))}{did_you_mean(key, TOP_LEVEL_KEYS)}",
                                file=fname, key=key)
    header = raw.get("pipeline", {})
    if not isinstance(header, dict):
        raise PipelineError("expected a table", file=fname, key="pipeline")
    for key, value in header.items():
        if key not in HEADER_KEYS:
            raise PipelineError(f"unknown key; expected one of {', '.join(sorted(HEADER_KEYS))}"
                                f"{did_you_mean(key, HEADER_KEYS)}", file=fname,
                                key=f"pipeline.{key}")
        if key in ("name", "description") and not isinstance(value, str):
            raise PipelineError(f"expected a string, got {value!r}", file=fname,
                                key=f"pipeline.{key}")
        if key == "name" and (not value or "/" in value or "\\" in value or value in (".", "..")):
            raise PipelineError(f"expected a plain name (used as runs/<name>), got {value!r}",
                                file=fname, key="pipeline.name")
        if key == "modifiers" and not (isinstance(value, list) and
                                       all(isinstance(v, str) for v in value)):
            raise PipelineError(f"expected a list of modifier files, got {value!r}",
                                file=fname, key="pipeline.modifiers")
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


# --- modifiers -------------------------------------------------------------------------------

def _modifier_list(order: list[Layer], extra, top: Layer) -> list[tuple[Source, set[str]]]:
    """Modifiers named in headers (bases first, in order), then ``--with``; each once, with
    the names of the files whose headers list it."""
    found: dict[str, tuple[Source, set[str]]] = {}
    for layer in order:
        for name in layer.raw.get("pipeline", {}).get("modifiers", []):
            src = _child(layer.source, name, "pipeline.modifiers")
            found.setdefault(src.key, (src, set()))[1].add(layer.name)
    for name in extra:
        try:
            src = source_of(name)
        except PipelineError as exc:
            raise PipelineError(exc.detail, file=str(name), key="--with") from None
        found.setdefault(src.key, (src, set()))
    return list(found.values())


def _apply_modifier(doc: dict, src: Source, top: Layer, listers: set[str] = frozenset()) -> None:
    fname = src.display
    raw = read_toml(src.path, display=fname)
    for key in raw:
        if key not in MODIFIER_KEYS:
            raise PipelineError(f"a modifier holds only [parameters] and [[edit]] tables (and "
                                f"a [pipeline] description); '{key}' belongs in a base file",
                                file=fname, key=key)
    _check_layout(raw, fname)
    for key in raw.get("pipeline", {}):
        if key not in MODIFIER_HEADER_KEYS:
            raise PipelineError("a modifier's [pipeline] table holds only 'description' "
                                "(modifiers are applied after the bases: they cannot extend)",
                                file=fname, key=f"pipeline.{key}")
    for name, value in raw.get("parameters", {}).items():
        key = f"parameters.{name}"
        where = doc["value_sources"].get(key)
        if where == top.name or where in listers:  # the file run, or one asking for it, decides
            doc["overridden"].append((key, fname, where))
            continue
        if where in doc["modifiers"] and doc["parameters"][name] != value:
            raise PipelineError(f"sets '{name}' = {value!r}, but modifier '{where}' set it to "
                                f"{doc['parameters'][name]!r}: set it in the pipeline file (or "
                                f"with --set) to say which", file=fname, key=key)
        if where is not None:
            doc["overridden"].append((key, where, fname))
        doc["parameters"][name] = value
        doc["value_sources"][key] = fname
    for k, edit in enumerate(raw.get("edit", [])):
        apply_edit(doc, edit, fname, f"edit[{k}]")
    doc["modifiers"].append(fname)
    doc["sources"].append(fname)


# --- output ----------------------------------------------------------------------------------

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
        "tools": clean(copy.deepcopy(doc["tools"])),
    }
