"""Executing a built pipeline: set-up, the tool tree, timing, interrupts, and clean finishing."""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from .build import Pipeline
from .errors import PipesphError, ToolFailed
from .interrupts import graceful_interrupts
from .stages import MOVED
from .state import Access, State
from .tool import Block, Tool, leaves, walk
from .variables import Field, Scalar


class Executor:
    """Runs tools on a state; keeps wall time and call counts per tool id."""

    def __init__(self, pipeline: Pipeline, state: State):
        self.pipeline, self.state = pipeline, state
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._access: dict[int, Access] = {}
        self._copy_plans: dict[int, tuple[set, set]] = {}

    def access(self, tool: Tool) -> Access:
        acc = self._access.get(id(tool))
        if acc is None:
            after = tool.after_body_inputs() if isinstance(tool, Block) else ()
            reads = {v.name: v for v in (*tool.inputs(), *after)}
            writes = {v.name: v for v in tool.outputs()}
            acc = Access(self.state, tool.id, reads, writes, tool=tool, executor=self)
            self._access[id(tool)] = acc
        return acc

    def execute(self, tool: Tool) -> None:
        start = time.perf_counter()
        acc = self.access(tool)
        if isinstance(tool, Block) and not tool.runs_as_leaf:
            tool.run_block(acc, lambda: self._run_body(tool))
        else:  # declared outputs are allocated on first access (Access.__getitem__)
            try:
                if (tool.moves_state and "wall" not in (tool.kinds or ())) or \
                        tool.kinds == ("fluid",):
                    self._run_fluid_only(tool, acc)
                else:
                    tool.run(acc)
            except PipesphError:
                raise
            except Exception as exc:
                s = self.state.scalars
                raise ToolFailed(f"tool {tool.id!r} ({tool.name}) failed at step "
                                 f"{s.get('step', 0)}, t = {s.get('t', 0.0):.6g} s: "
                                 f"{type(exc).__name__}: {exc}") from exc
        self.seconds[tool.id] += time.perf_counter() - start
        self.calls[tool.id] += 1

    def _run_fluid_only(self, tool: Tool, acc: Access) -> None:
        """Run a tool that moves the state (or declares ``kinds = ("fluid",)``); the wall rows
        of r, u, rho, rho_dev are put back as they were (the schemes never integrate walls;
        prescribed motion is a tool of its own that declares ``kinds = ("fluid", "wall")``)."""
        rows = self.state.wall_rows()
        if rows is None:
            tool.run(acc)
            return
        fields = self.state.fields
        kept = {name: fields[name][rows].copy() for name in MOVED if name in fields}
        tool.run(acc)
        for name, values in kept.items():
            fields[name][rows] = values

    def _run_body(self, block: Block) -> None:
        for child in block.body:
            self.execute(child)

    def execute_on_copy(self, block: Block, keep=()) -> None:
        """Run ``block``'s body on a scratch copy of the state (see ``Access.run_on_copy``)."""
        live = self.state
        plan = self._copy_plans.get(id(block))
        if plan is None:  # what the body reads and which scalars it writes: fixed by the tree
            tools = [t for c in block.body for t in walk(c)]
            needed = {v.name for t in tools for v in (*t.inputs(), *t.accumulated())}
            written = {v.name for t in tools for v in t.outputs() if isinstance(v, Scalar)}
            plan = self._copy_plans[id(block)] = (needed | set(keep) | {"id"}, written)
        needed, written = plan
        copy = State(ndim=live.ndim, real=live.real, n=live.n, box=live.box)
        copy.fields = {k: live.fields[k].copy() for k in needed if k in live.fields}
        copy.scalars = dict(live.scalars)
        copy.resources = dict(live.resources)
        copy.declarations = dict(live.declarations)
        scratch = Executor(self.pipeline, copy)
        scratch.seconds, scratch.calls = self.seconds, self.calls  # one profile
        for child in block.body:
            scratch.execute(child)
        for name in written:
            if name in copy.scalars:
                live.scalars[name] = copy.scalars[name]
                live.declarations.setdefault(name, copy.declarations.get(name))
        if keep:
            where = np.empty(live.n, dtype=np.int64)  # position in the copy of each id
            where[copy.fields["id"]] = np.arange(live.n)
            rows = where[live.fields["id"]]
            for name in keep:
                live.fields[name] = np.ascontiguousarray(copy.fields[name][rows])
                live.declarations.setdefault(name, copy.declarations.get(name))

    def profile(self) -> list[tuple[str, int, float]]:
        """(tool id, calls, seconds) for every leaf, slowest first."""
        units = {t.id for t in leaves(self.pipeline.root)}
        rows = [(tid, self.calls[tid], self.seconds[tid]) for tid in self.seconds if tid in units]
        return sorted(rows, key=lambda r: -r[2])


def _writes_fields(tool: Tool) -> bool:
    return any(isinstance(v, Field) for t in walk(tool) for v in t.outputs())


def run_pipeline(pipeline: Pipeline, state: State | None = None,
                 resume: bool = False) -> tuple[State, Executor]:
    """Run a built pipeline to the end. Every tool's ``finish`` is called, also on failure.

    With ``resume`` (``state`` from a checkpoint), the top-level tools before the time loop
    that write particle fields (the case, initial evaluations) are skipped; configuration
    tools (kernel, time step) run again.
    """
    ctx = pipeline.context
    state = state or State(ndim=ctx.ndim, real=ctx.real)
    tools = list(pipeline.walk())
    executor = Executor(pipeline, state)
    ok = False
    try:
        for tool in tools:
            tool.setup(state)
        with graceful_interrupts(state):
            if resume:
                looping = False
                for tool in pipeline.root.body:
                    looping = looping or getattr(tool, "time_loop", False)
                    if looping or not _writes_fields(tool):
                        executor.execute(tool)
            else:
                executor.execute(pipeline.root)
        ok = True
    finally:
        for tool in reversed(tools):
            try:
                tool.finish(state, ok)
            except Exception:  # noqa: BLE001 - finishing must not hide the first error
                if ok:
                    raise
    return state, executor
