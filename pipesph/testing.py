"""Helpers to test one tool (or a few) on hand-made arrays, for pipesph and plugin authors.

    from pipesph.testing import make_state, run_tool

    state = make_state(rho=np.full(10, 1.01))
    run_tool("eos.linear", state, c0=10.0)
    state.fields["p"]  # -> 0.01 * 100

``run_tool`` builds the tool exactly as a pipeline would (parameters checked and converted),
checks that what it reads exists, and runs it through the same access layer (read-only views
for reads), so misuse fails as it would in a run.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from .engine.build import BuildContext, build_pipeline
from .engine.errors import PipelineError
from .engine.registry import get_registry
from .engine.runner import Executor, run_pipeline
from .engine.state import Box, State
from .engine.tool import Tool
from .engine.variables import Field, Scalar


def make_state(ndim: int = 2, precision: str = "float64", box: Box | None = None,
               scalars: dict | None = None, **fields: Any) -> State:
    """A state holding the given particle fields (all of one length N) and scalars.

    Given ``rho`` but no ``rho_dev``, the stored deviation ``rho_dev = rho - rho0`` is added
    (``rho0`` from ``scalars``, default 1), as a case tool would.
    """
    scalars = dict(scalars or {})
    if "rho" in fields or "rho_dev" in fields:
        scalars.setdefault("rho0", 1.0)  # the case's reference density
    if "rho" in fields and "rho_dev" not in fields:
        fields["rho_dev"] = np.asarray(fields["rho"], dtype=float) - scalars["rho0"]
    state = State(ndim=ndim, real=np.dtype(precision), box=box)
    n = None
    for name, value in fields.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "f":
            arr = arr.astype(state.real)
        arr = np.ascontiguousarray(arr)
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise ValueError(f"field {name!r} has {arr.shape[0]} particles, expected {n}")
        state.fields[name] = arr
    if n:
        state.create_particles(n)
    state.scalars.update(scalars)
    return state


def context(ndim: int = 2, precision: str = "float64", parameters: dict | None = None,
            out_dir=None) -> BuildContext:
    return BuildContext(registry=get_registry(), ndim=ndim, real=np.dtype(precision),
                        parameters=dict(parameters or {}), out_dir=out_dir)


def make_tool(name_or_class, ctx: BuildContext | None = None, body: list[Tool] | None = None,
              id: str | None = None, **params) -> Tool:
    """Instantiate a registered tool (by name) or a Tool class with checked parameters."""
    ctx = ctx or context()
    cls = ctx.registry.tool(name_or_class) if isinstance(name_or_class, str) else name_or_class
    declared = cls.parameters()
    values = {}
    for key, value in params.items():
        if key not in declared:
            raise PipelineError(f"unknown parameter; {cls.name} takes {sorted(declared)}",
                                tool=id or cls.name, key=key)
        converted, problem = declared[key].convert(value)
        if problem:
            raise PipelineError(problem, tool=id or cls.name, key=key)
        values[key] = converted
    missing = [k for k, p in declared.items() if p.required and k not in values]
    if missing:
        raise PipelineError(f"missing required parameters {missing}", tool=id or cls.name)
    tool = cls(id or cls.name, values, ctx)
    if body is not None:
        tool.body = list(body)
    tool.validate()
    return tool


def run_tool(tool, state: State, ctx: BuildContext | None = None, **params) -> State:
    """Run one tool (a Tool, or a registered name plus parameters) on ``state``."""
    if not isinstance(tool, Tool):
        ctx = ctx or context(state.ndim, state.real.name)
        tool = make_tool(tool, ctx, **params)
    for var in tool.inputs():
        present = (var.name in state.fields if isinstance(var, Field) else
                   var.name in state.scalars if isinstance(var, Scalar) else
                   var.name in state.resources)
        if not present:
            raise KeyError(f"tool {tool.id!r} reads {var.name!r}, which the state lacks")
    # the tool's context reaches the executor, so ``access.comm`` is the context's (a test
    # under mpiexec sets ``context().comm``); serial otherwise
    holder = SimpleNamespace(context=tool.context) if tool.context is not None else None
    executor = Executor(pipeline=holder, state=state)
    tool.setup(state)
    executor.execute(tool)
    return state


def rates_state(r, u, rho, m, box: Box | None = None, *, kernel: str = "wendland_quintic",
                h: float, p=None, precision: str = "float64") -> State:
    """A state ready for ``sph.interactions``: fields, kernel, h and support set."""
    r = np.asarray(r, dtype=float)
    ndim = r.shape[1]
    fields = dict(r=r, u=u, rho=rho, m=m, id=np.arange(r.shape[0]))
    if p is not None:
        fields["p"] = p
    state = make_state(ndim, precision, box=box, **fields)
    k = get_registry().kernel(kernel)
    state.scalars["h"] = h
    state.scalars["support"] = k.support * h
    state.resources["kernel"] = k
    return state


def interactions(state: State, terms: list[str | tuple[str, dict]]) -> State:
    """Cell-list search, then one fused group of ``terms`` (names or (name, params)).

    Particles are reordered by cell: compare results through ``state.fields["id"]``, or use
    :func:`in_original_order`.
    """
    ctx = context(state.ndim, state.real.name)
    run_tool("neighbours.cell_list", state, ctx)
    body = []
    for k, term in enumerate(terms):
        name, params = (term, {}) if isinstance(term, str) else term
        body.append(make_tool(name, ctx, id=f"term{k}", **params))
    group = make_tool("sph.interactions", ctx, body=body, id="sums")
    return run_tool(group, state, ctx)


def in_original_order(state: State, name: str) -> np.ndarray:
    """Field ``name`` sorted back to the original particle numbering (field ``id``)."""
    order = np.argsort(state.fields["id"], kind="stable")
    return state.fields[name][order]


def booked_jumps(run_dir, running_sum: str):
    """(E_total(t) - E_total(0), the running sum ``running_sum`` (``E_shift``, ``E_reinit``),
    the records' steps) from ``run_dir/series.nc``, energies over E_k(0): a tool that changes
    the energy between records books it so, and the books close where
    ``drift[1:] == booked[:-1]``. Checks the per-step variable ``d<running_sum>`` carries
    units and long_name and sums to the running sum."""
    import xarray as xr

    per_step = "d" + running_sum
    with xr.open_dataset(Path(run_dir) / "series.nc") as s:
        ek0 = float(s["E_k"][0])
        drift = (s["E_total"] - s["E_total"][0]).values / ek0
        booked = s[running_sum].values / ek0
        attrs = s[per_step].attrs
        assert attrs.get("units") == "J" and attrs.get("long_name"), per_step
        assert np.allclose(np.cumsum(s[per_step].values) / ek0, booked, rtol=0, atol=1e-15)
        return drift, booked, s["step"].values


def run_pipeline_text(text: str, overrides: dict | None = None, base_dir: str | Path = ".",
                      out_dir=None):
    """Build and run a pipeline given as TOML text (``extend`` paths relative to base_dir)."""
    from .engine.loader import load_text

    doc = load_text(text, str(Path(base_dir) / "_inline_pipeline.toml"), overrides)
    pipeline = build_pipeline(doc, get_registry(), out_dir=out_dir)
    state, executor = run_pipeline(pipeline)
    return state, executor


def registry():
    """The registry of installed tools, kernels and cases (``.tools``, ``.origin``, ...)."""
    return get_registry()


@contextmanager
def use_plugin(module, name: str | None = None):
    """Within the block, ``module`` (its ``@hookimpl`` functions) is registered as if it were
    an installed plugin: pipelines, ``pipesph.run`` and these helpers see its tools, kernels
    and cases. For testing a plugin before (or without) installing its package."""
    from .engine import registry as _registry

    name = name or module.__name__.split(".")[0]
    installed = get_registry()
    if installed.manager is not None and installed.manager.is_registered(module):
        yield installed  # already installed: nothing to add
        return
    saved = dict(_registry._CACHE)
    reg = get_registry(extra=((name, module),))
    _registry._CACHE[(True, _registry.disabled_plugins())] = reg
    try:
        yield reg
    finally:
        _registry._CACHE.clear()
        _registry._CACHE.update(saved)


__all__ = ["registry", "use_plugin", "make_state", "make_tool", "run_tool", "rates_state", "interactions",
           "in_original_order", "run_pipeline_text", "context"]
