"""From a resolved document to a checked tree of tool instances.

Checks done here, before anything runs: unknown tools (with close matches), unknown, missing
or mistyped parameters, bodies where none is allowed, empty loops, and the data flow (a field
or scalar read before any tool writes it, conflicting declarations). Every error names the
file, the tool id and the key.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import contracts, interrupts
from .accumulate import check_partial_sums, insert_adds
from .edits import RESERVED_ENTRY_KEYS
from .edits import did_you_mean as _did_you_mean
from .errors import PipelineError, PipesphError, ToolFailed
from .liveness import dead_outputs
from .pipeline_parameters import check_unused_parameters, leaf, parameter_values, substitute
from .registry import Registry, get_registry
from .stages import check_states
from .standard import STANDARD, compatible
from .tool import Block, PairTerm, Sequence, Tool, walk
from .variables import Field, Resource, Scalar

PRECISIONS = {"float64": np.float64, "float32": np.float32}


@dataclass
class BuildContext:
    """What every tool instance can see of the run it belongs to."""

    registry: Registry
    ndim: int
    real: np.dtype
    parameters: dict[str, Any]
    out_dir: Path | None = None
    quiet: bool = True
    document: dict = field(default_factory=dict)
    provenance_toml: str = ""  # resolved pipeline + versions, for output attributes
    resumed_at: int | None = None  # step of the checkpoint a resumed run started from
    #: the communicator of a distributed run (``pipesph.parallel``); None: serial
    comm: Any = None


@dataclass
class Pipeline:
    """A built, checked pipeline: ``root`` is a sequence block holding the main tool list."""

    root: Block
    context: BuildContext
    document: dict

    def walk(self):
        yield from walk(self.root)


def build_pipeline(doc: dict, registry: Registry | None = None, out_dir=None,
                   quiet: bool = True) -> Pipeline:
    registry = registry or get_registry()
    params = parameter_values(doc)
    header = doc["pipeline"]
    where = value_source(doc, "pipeline.dimension", header.get("dimension"))
    ndim = substitute(header.get("dimension", 2), params, file=where, tool=None,
                      key="pipeline.dimension")
    if ndim not in (2, 3) or isinstance(ndim, bool):
        raise PipelineError(f"expected 2 or 3, got {ndim!r}", file=where, key="pipeline.dimension")
    where = value_source(doc, "pipeline.precision", header.get("precision"))
    precision = substitute(header.get("precision", "float64"), params, file=where, tool=None,
                           key="pipeline.precision")
    if not isinstance(precision, str) or precision not in PRECISIONS:
        raise PipelineError(f"expected one of {', '.join(map(repr, PRECISIONS))}, got {precision!r}",
                            file=where, key="pipeline.precision")
    ctx = BuildContext(registry=registry, ndim=ndim, real=np.dtype(PRECISIONS[precision]),
                       parameters=params, out_dir=Path(out_dir) if out_dir else None, quiet=quiet,
                       document=doc)
    root = Sequence("pipeline", {}, ctx)
    root.body = _build_list(doc["tools"], doc, ctx, prefix="", stack=())
    insert_adds(root, ctx)
    if not root.body:
        raise PipelineError("the pipeline has no tools ([[tools]] is empty)",
                            file=leaf(doc), key="tools")
    try:
        check_dataflow(root)
        check_partial_sums(root)
        check_states(root)
    except PipelineError as exc:
        raise PipelineError(exc.detail + _parameter_files(doc, exc.file), file=exc.file,
                            tool=exc.tool, key=exc.key) from None
    doc["warnings"] = check_unused_parameters(doc) if doc.get("check_unused", True) else []
    where = value_source(doc, "pipeline.skip_unused_terms", header.get("skip_unused_terms"))
    skip = substitute(header.get("skip_unused_terms", True), params, file=where, tool=None,
                      key="pipeline.skip_unused_terms")
    if not isinstance(skip, bool):
        raise PipelineError(f"expected true or false, got {skip!r}", file=where,
                            key="pipeline.skip_unused_terms")
    if skip:
        skip_unused_terms(root)
    for tool in walk(root):
        try:
            tool.check_pipeline(root)
        except ValueError as exc:
            src = getattr(tool, "source", None)
            raise PipelineError(str(exc) + _parameter_files(doc, src), file=src,
                                tool=tool.id) from None
    return Pipeline(root=root, context=ctx, document=doc)


def skip_unused_terms(root: Block) -> dict[str, list[str]]:
    """Every interaction group leaves out the terms whose outputs no tool reads before they
    are written again (:mod:`pipesph.engine.liveness`); returns ``{group id: skipped term
    ids}`` for the groups that skip any."""
    dead = dead_outputs(root)
    skipped = {}
    for tool in walk(root):
        unused = dead.get(id(tool))
        if unused and hasattr(tool, "skip_outputs"):
            ids = tool.skip_outputs(unused)
            if ids:
                skipped[tool.id] = ids
    return skipped


def value_source(doc: dict, key: str, raw=None) -> str:
    """The file (or ``--set NAME``) that set ``key`` ("parameters.x", "pipeline.dimension");
    for a ``"$name"`` value, where the parameter was set."""
    sources = doc.get("value_sources", {})
    if isinstance(raw, str) and raw.startswith("$"):
        return sources.get(f"parameters.{raw[1:]}", leaf(doc))
    return sources.get(key, leaf(doc))


def _also_from(doc: dict, entry: dict, src: str) -> str:
    """' (values set in: ...)' naming the files that set the parameters an entry refers to."""
    files = []
    for key, raw in entry.items():
        if key in RESERVED_ENTRY_KEYS:
            continue
        where = entry.get("_key_sources", {}).get(key) or \
            (value_source(doc, "", raw) if isinstance(raw, str) and raw.startswith("$") else src)
        if where != src and where not in files:
            files.append(where)
    for key in ("pipeline.dimension", "pipeline.precision"):
        where = doc.get("value_sources", {}).get(key)
        raw = doc.get("pipeline", {}).get(key.split(".")[1])
        if where and isinstance(raw, str) and raw.startswith("$"):  # "$ndim": where it was set
            where = value_source(doc, key, raw)
        if where and where != src and where not in files:
            files.append(where)
    return f" (values set in: {', '.join(files)})" if files else ""


def _parameter_files(doc: dict, src) -> str:
    """' (parameters set in: ...)': the files other than ``src`` that set values."""
    files = []
    for where in doc.get("value_sources", {}).values():
        if where != src and where not in files and not where.startswith("--set"):
            files.append(where)
    files = [f for f in files if f != doc["sources"][0] or len(doc["sources"]) == 1]
    return f" (parameters set in: {', '.join(files)})" if files else ""


def _build_list(entries, doc, ctx, prefix, stack) -> list[Tool]:
    tools = []
    for entry in entries:
        tool = _build_entry(entry, doc, ctx, prefix, stack)
        if tool is not None:
            tools.append(tool)
    return tools


def _build_entry(entry: dict, doc: dict, ctx: BuildContext, prefix: str, stack) -> Tool | None:
    src, tid = entry["_source"], entry["id"]
    qid = f"{prefix}{tid}"
    params = ctx.parameters
    raw_enabled = entry.get("enabled", True)
    where = value_source(doc, "", raw_enabled) if isinstance(raw_enabled, str) else src
    enabled = substitute(raw_enabled, params, file=where, tool=qid, key="enabled")
    if not isinstance(enabled, bool):
        via = f" (from {raw_enabled})" if where != src else ""
        raise PipelineError(f"expected true or false, got {enabled!r}{via}", file=where, tool=qid,
                            key="enabled")
    if not enabled:
        return None
    if "use" in entry:
        name = entry["use"]
        if not isinstance(name, str):
            raise PipelineError(f"expected a block name (a string), got {name!r}", file=src,
                                tool=qid, key="use")
        if name not in doc["blocks"]:
            raise PipelineError(f"no block named {name!r}{_did_you_mean(name, doc['blocks'])}; "
                                f"defined blocks: {', '.join(sorted(doc['blocks'])) or 'none'}",
                                file=src, tool=qid, key="use")
        if name in stack:
            raise PipelineError(f"block {name!r} uses itself ({' -> '.join((*stack, name))})",
                                file=src, tool=qid, key="use")
        extra = set(entry) - {"id", "use", "enabled", "doc", "_source"}
        if extra:
            raise PipelineError(f"a 'use' entry takes no parameters, got {', '.join(sorted(extra))}",
                                file=src, tool=qid, key=sorted(extra)[0])
        block = Sequence(qid, {}, ctx)
        block.use = name
        block.body = _build_list(doc["blocks"][name], doc, ctx, f"{qid}.", (*stack, name))
        block.source = src
        return block
    name = entry["tool"]
    if not isinstance(name, str):
        raise PipelineError(f"expected a tool name (a string), got {name!r}", file=src,
                            tool=qid, key="tool")
    try:
        cls = ctx.registry.tool(name)
    except KeyError as exc:
        raise PipelineError(exc.args[0], file=src, tool=qid, key="tool") from None
    declared = cls.parameters()
    values = {}
    for key, raw in entry.items():
        if key in RESERVED_ENTRY_KEYS:
            continue
        key_src = entry.get("_key_sources", {}).get(key, src)
        if key not in declared:
            expected = ", ".join(sorted(declared)) or "none"
            raise PipelineError(f"unknown parameter{_did_you_mean(key, declared)}; {name} takes: "
                                f"{expected}", file=key_src, tool=qid, key=key)
        value = substitute(raw, params, file=key_src, tool=qid, key=key)
        converted, problem = declared[key].convert(value)
        if problem:
            via = f" (from {raw})" if isinstance(raw, str) and raw.startswith("$") else ""
            raise PipelineError(problem + via, file=value_source(doc, "", raw) if via else key_src,
                                tool=qid, key=key)
        values[key] = converted
    for key, p in declared.items():
        if p.required and key not in values:
            raise PipelineError(f"missing required parameter ({p.describe_type()}: {p.doc})",
                                file=src, tool=qid, key=key)
    try:
        tool = cls(qid, values, ctx)
    except (ValueError, TypeError) as exc:
        raise PipelineError(str(exc) + _also_from(doc, entry, src), file=src, tool=qid) from None
    except Exception as exc:  # noqa: BLE001 - a bug in the tool's configure(): say whose
        raise _plugin_code_failed(ctx, src, qid, name, "configure()", exc) from exc
    tool.source = src
    tool.key_sources = dict(entry.get("_key_sources", {}))
    if "body" in entry:
        if not isinstance(tool, Block):
            raise PipelineError(f"{name} is not a block and takes no body", file=src, tool=qid,
                                key="body")
        tool.body = _build_list(entry["body"], doc, ctx, f"{qid}.", stack)
        for child in tool.body:
            if not isinstance(child, tool.body_type):
                raise PipelineError(f"the body of {name} accepts only "
                                    f"{tool.body_type.__name__} tools; {child.name!r} is not one",
                                    file=getattr(child, "source", src), tool=child.id, key="tool")
    if isinstance(tool, Block) and tool.requires_body and not tool.body:
        raise PipelineError(f"{name} needs a non-empty body ([[...body]] tools)", file=src,
                            tool=qid, key="body")
    try:
        tool.validate()
    except ValueError as exc:
        raise PipelineError(str(exc) + _also_from(doc, entry, src), file=src, tool=qid) from None
    except Exception as exc:  # noqa: BLE001
        raise _plugin_code_failed(ctx, src, qid, name, "validate()", exc) from exc
    problem = contracts.pair_constants_problem(tool) if isinstance(tool, PairTerm) else None
    if problem:
        raise PipelineError(f"{problem} ({_plugin_of(ctx, name)})", file=src, tool=qid)
    return tool


def _plugin_of(ctx, name: str) -> str:
    plugin = ctx.registry.origin.get(name, "?")
    return f"plugin {plugin!r}"


def _plugin_code_failed(ctx, src, qid: str, name: str, method: str, exc: Exception):
    """A tool's own code raised something other than the ValueError of a bad value: a bug in
    its plugin, reported with the file, the tool id, the tool and the plugin (exit 1). A
    pipesph error, or a signal Python wrapped, is raised as it is."""
    if isinstance(exc, PipesphError):
        raise exc
    interrupts.reraise_wrapped(exc)
    return ToolFailed(f"{src}, tool '{qid}' ({name}, {_plugin_of(ctx, name)}): {method} "
                      f"raised {type(exc).__name__}: {exc}")


# --- data flow ---------------------------------------------------------------------------------

def _kind(var) -> str:
    return {Field: "field", Scalar: "scalar", Resource: "resource"}[type(var)]


def check_dataflow(root: Block, available: dict | None = None) -> dict:
    """Walk the tree in execution order; a read before any write is an error."""
    available = dict(available or {})
    _walk_flow(root, available, inside_group=False)
    return available


def _declare(var, tool: Tool, available: dict) -> None:
    known = STANDARD.get(var.name)
    if known is not None and not compatible(var, known):
        raise PipelineError(f"declares {var!r}, but {var.name!r} is a standard variable "
                            f"declared as {known!r}", file=getattr(tool, "source", None),
                            tool=tool.id, key=var.name)
    old = available.get(var.name)
    if old is not None:
        same = type(old) is type(var) and getattr(old, "dims", None) == getattr(var, "dims", None)
        if not same:
            raise PipelineError(f"declares {_kind(var)} {var.name!r}{_dims(var)}, but it was "
                                f"declared as {_kind(old)}{_dims(old)} before",
                                file=getattr(tool, "source", None), tool=tool.id, key=var.name)
        if isinstance(var, (Field, Scalar)) and old.units != var.units and "?" not in (old.units, var.units):
            raise PipelineError(f"declares {var.name!r} in units '{var.units}', but it was "
                                f"declared in '{old.units}' before",
                                file=getattr(tool, "source", None), tool=tool.id, key=var.name)
        return
    available[var.name] = var


def _dims(var) -> str:
    return f" with dims {var.dims}" if isinstance(var, Field) else ""


def _check_reads(tool: Tool, reads, available: dict) -> None:
    for var in reads:
        if var.name not in available:
            raise PipelineError(f"reads {_kind(var)} {var.name!r} before any tool writes it "
                                "(add a tool that writes it earlier, or check the order)",
                                file=getattr(tool, "source", None), tool=tool.id, key=var.name)
        _declare(var, tool, available)


def _walk_flow(tool: Tool, available: dict, inside_group: bool) -> None:
    if isinstance(tool, PairTerm) and not inside_group:
        raise PipelineError(f"{tool.name} is a pair term: it must sit in the body of an "
                            "interaction group (tool = \"sph.interactions\")",
                            file=getattr(tool, "source", None), tool=tool.id, key="tool")
    if isinstance(tool, Block):
        group = tool.runs_as_leaf
        _check_reads(tool, tool.inputs(), available)
        if group:
            for var in tool.outputs():
                _declare(var, tool, available)
            return
        for var in tool.outputs():  # loop variables (t, step, counters) exist inside the body
            _declare(var, tool, available)
        for child in tool.body:
            _walk_flow(child, available, inside_group=False)
        problem = tool.check_body(written_by_body(tool))
        if problem:
            edited = getattr(tool, "key_sources", {})  # an edit that changed this loop
            src = next(iter(edited.values())) if edited else getattr(tool, "source", None)
            raise PipelineError(problem, file=src, tool=tool.id, key="body")
        _check_reads(tool, tool.after_body_inputs(), available)
        return
    _check_reads(tool, (*tool.inputs(), *tool.accumulated()), available)
    for var in tool.outputs():
        _declare(var, tool, available)
    if tool.creates_particles:  # every particle has a kind (fluid unless the case says)
        _declare(STANDARD["kind"], tool, available)


def written_by_body(block: Block) -> set[str]:
    """Names written by any tool nested in ``block``'s body."""
    names: set[str] = set()
    for child in block.body:
        for tool in walk(child):
            names.update(v.name for v in tool.outputs())
    return names
