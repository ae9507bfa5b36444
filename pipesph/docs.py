"""Text descriptions of registered tools for ``pipesph tools``."""
from __future__ import annotations

from .engine.registry import Registry, unknown_name_message
from .engine.errors import PipelineError
from .engine.tool import Block, PairTerm
from .engine.variables import Field, Resource, Scalar


def _kind(cls) -> str:
    if issubclass(cls, PairTerm):
        return "term"
    if cls.creates_particles:
        return "case"
    if issubclass(cls, Block):
        return "block"
    return "tool"


def list_tools(reg: Registry) -> str:
    rows = [f"{'name':34s} {'kind':6s} {'plugin':14s} summary"]
    for name in sorted(reg.tools):
        cls = reg.tools[name]
        rows.append(f"{name:34s} {_kind(cls):6s} {reg.origin[name]:14s} {cls.summary()}")
    rows.append("")
    rows.append("kernels: " + ", ".join(sorted(reg.kernels)))
    rows.append("`pipesph tools NAME` shows a tool's reads, writes and parameters.")
    return "\n".join(rows)


def _var(v) -> str:
    if isinstance(v, Field):
        shape = "(N, dim)" if v.is_vector else "(N,)"
        return f"  field  {v.name:16s} {shape:9s} [{v.units}] {v.doc}"
    if isinstance(v, Scalar):
        return f"  scalar {v.name:16s} {'':9s} [{v.units}] {v.doc}"
    if isinstance(v, Resource):
        return f"  object {v.name:16s} {'':9s} {v.doc}"
    return f"  {v!r}"


def describe_tool(reg: Registry, name: str) -> str:
    if name not in reg.tools:
        raise PipelineError(unknown_name_message("tool", name, reg.tools), key="tools NAME")
    cls = reg.tools[name]
    lines = [f"{name} ({_kind(cls)}, from plugin {reg.origin[name]!r})", ""]
    lines += ["  " + line.strip() for line in (cls.__doc__ or "").strip().splitlines()]
    lines += ["", "reads (by default):"] + [_var(v) for v in cls.reads] or ["  -"]
    lines += ["writes (by default):"] + [_var(v) for v in cls.writes]
    lines += ["parameters:"]
    for pname, p in cls.parameters().items():
        default = "required" if p.required else f"default {p.default!r}"
        units = f" [{p.units}]" if p.units else ""
        choices = f" one of {p.choices}" if p.choices else ""
        lines.append(f"  {pname:16s} {p.describe_type()}{units}, {default}{choices}: {p.doc}")
    if issubclass(cls, PairTerm):
        lines += ["", "Use it inside an interaction group: tool = \"sph.interactions\"."]
    return "\n".join(lines)
