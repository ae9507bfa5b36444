"""Text descriptions of registered tools for ``pipesph tools``."""
from __future__ import annotations

from .engine.errors import PipelineError
from .engine.registry import Registry, unknown_name_message
from .engine.tool import Block, PairTerm, Tool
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
    rows.append("`pipesph tools NAME` shows a tool's reads, writes and parameters (or a "
                "kernel's support and normalisation).")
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


def _probe(reg: Registry, cls):
    """An instance with default parameters (required ones given plain values), to ask it
    what it reads and writes; None if it cannot be built outside a pipeline."""
    import numpy as np

    from .engine.build import BuildContext

    ctx = BuildContext(registry=reg, ndim=2, real=np.dtype("float64"), parameters={})
    values = {}
    for pname, p in cls.parameters().items():
        if p.required:
            values[pname] = (p.choices[0] if p.choices else
                             {float: 1.0, int: 1, str: "x", bool: False, list: []}[p.type])
    try:
        return cls(cls.name, values, ctx)
    except Exception:  # noqa: BLE001 - fall back to the class declarations
        return None


def describe_kernel(reg: Registry, name: str) -> str:
    kernel = reg.kernels[name]
    lines = [f"{name} (kernel, from plugin {reg.origin.get('kernel:' + name, '?')!r})", ""]
    lines.append(f"  W(r, h) = C_d / h^d f(r / h), zero for r >= {kernel.support:g} h.")
    lines.append("  Normalisation C_d: " + ", ".join(f"{d}-D {c:.6g}"
                                                    for d, c in sorted(kernel.norms.items())) + ".")
    lines.append(f"  Select it with the pipeline parameter kernel = \"{name}\" (tool sph.kernel).")
    return "\n".join(lines)


def describe_tool(reg: Registry, name: str) -> str:
    if name not in reg.tools and name in reg.kernels:
        return describe_kernel(reg, name)
    if name not in reg.tools:
        known = [*reg.tools, *reg.kernels]
        raise PipelineError(unknown_name_message("tool or kernel", name, known)
                            + reg.disabled_hint(), key="tools NAME")
    cls = reg.tools[name]
    lines = [f"{name} ({_kind(cls)}, from plugin {reg.origin[name]!r})", ""]
    lines += ["  " + line.strip() for line in (cls.__doc__ or "").strip().splitlines()]
    probe = _probe(reg, cls)
    reads = probe.inputs() if probe is not None else cls.reads
    writes = probe.outputs() if probe is not None else cls.writes
    varies = cls.inputs is not Tool.inputs or cls.outputs is not Tool.outputs
    note = " (with default parameters; they change with the parameters)" if varies else ""
    lines += ["", f"reads{note}:"] + ([_var(v) for v in reads] or ["  -"])
    lines += [f"writes{note}:"] + ([_var(v) for v in writes] or ["  -"])
    lines += ["parameters:"]
    for pname, p in cls.parameters().items():
        default = "required" if p.required else f"default {p.default!r}"
        units = f" [{p.units}]" if p.units else ""
        choices = f" one of {p.choices}" if p.choices else ""
        lines.append(f"  {pname:16s} {p.describe_type()}{units}, {default}{choices}: {p.doc}")
    if issubclass(cls, PairTerm):
        lines += ["", "Use it inside an interaction group: tool = \"sph.interactions\"."]
    return "\n".join(lines)
