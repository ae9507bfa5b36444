"""Executing a built pipeline: set-up, the tool tree, timing, interrupts, and clean finishing."""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from .build import Pipeline
from .comm import SERIAL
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
                if self.comm.distributed and _root_only(tool):
                    self._run_on_root(tool)
                elif (tool.moves_state and "wall" not in (tool.kinds or ())) or \
                        tool.kinds == ("fluid",):
                    self._run_fluid_only(tool, acc)
                else:
                    tool.run(acc)
                if tool.marks_step_start:  # t_n: prescribed wall motion's stage times
                    self.state.resources["t_step_start"] = float(self.state.scalars.get("t", 0.0))
            except PipesphError:
                raise
            except Exception as exc:
                s = self.state.scalars
                raise ToolFailed(f"tool {tool.id!r} ({tool.name}) failed at step "
                                 f"{s.get('step', 0)}, t = {s.get('t', 0.0):.6g} s: "
                                 f"{type(exc).__name__}: {exc}") from exc
        self.seconds[tool.id] += time.perf_counter() - start
        self.calls[tool.id] += 1

    @property
    def comm(self):
        return getattr(getattr(self.pipeline, "context", None), "comm", None) or SERIAL

    def _run_on_root(self, tool: Tool) -> None:
        """A distributed run: a tool that records the whole state (a writer, a checkpoint)
        runs on rank 0 with every rank's particles gathered (:func:`gather_state`), when
        rank 0 says it is due (``wants_state``); its scalars and its exception, if any,
        reach every rank."""
        comm = self.comm
        wants = getattr(tool, "wants_state", None)
        due = True if wants is None else comm.bcast(bool(wants(self.state))
                                                    if comm.is_root else None)
        if not due:
            return
        whole = gather_state(self.state, comm, fields=getattr(tool, "snapshot_fields", True))
        outcome = None
        if comm.is_root:
            reads = {v.name: v for v in tool.inputs()}
            writes = {v.name: v for v in tool.outputs()}
            try:
                tool.run(Access(whole, tool.id, reads, writes, tool=tool, executor=self))
                outcome = ("ok", {name: whole.scalars[name] for name, v in writes.items()
                                  if isinstance(v, Scalar) and name in whole.scalars})
            except Exception as exc:  # noqa: BLE001 - every rank raises it below
                outcome = ("error", _portable(exc))
        kind, value = comm.bcast(outcome)
        if kind == "error":
            raise value
        self.state.scalars.update(value)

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
        motion = self.state.resources.get("wall_motion")
        offset = tool.stage_offset
        if motion is not None and offset is not None:  # walls to the stage's time
            s = self.state.scalars
            motion.apply(self.state, self.state.resources.get("t_step_start", s.get("t", 0.0))
                         + offset * float(s["dt"]))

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
        motion = live.resources.get("wall_motion")  # the copy's stages move its walls too
        if motion is not None:
            needed = needed | set(motion.fields)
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
            rows = _rows_of_ids(copy.fields["id"], live.fields["id"])
            for name in keep:
                live.fields[name] = np.ascontiguousarray(copy.fields[name][rows])
                live.declarations.setdefault(name, copy.declarations.get(name))

    def profile(self) -> list[tuple[str, int, float]]:
        """(tool id, calls, seconds) for every leaf, slowest first."""
        units = {t.id for t in leaves(self.pipeline.root)}
        rows = [(tid, self.calls[tid], self.seconds[tid]) for tid in self.seconds if tid in units]
        return sorted(rows, key=lambda r: -r[2])


def _rows_of_ids(ids: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Rows of ``ids`` holding each of ``wanted`` (the same set of ids, in another order).
    Ids are 0..N-1 in a serial run and any subset of them on one rank of a distributed one."""
    n = len(ids)
    if n and int(ids.max()) < n:  # the ids are 0..n-1: direct lookup
        where = np.empty(n, dtype=np.int64)
        where[ids] = np.arange(n)
        return where[wanted]
    order = np.argsort(ids, kind="stable")
    return order[np.searchsorted(ids, wanted, sorter=order)]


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
        comm = getattr(ctx, "comm", None) or SERIAL
        whole = gather_state(state, comm) if comm.distributed and ok else state
        for tool in reversed(tools):
            target = state
            if comm.distributed and _root_only(tool):
                if not comm.is_root:
                    continue  # rank 0 records and closes
                target = whole if ok else state
            try:
                tool.finish(target, ok)
            except Exception:  # noqa: BLE001 - finishing must not hide the first error
                if ok:
                    raise
    if comm.distributed and ok and comm.is_root:
        return whole, executor
    return state, executor


def _root_only(tool: Tool) -> bool:
    """Whether a distributed run gives the tool the gathered state on rank 0 only."""
    return tool.reads_all and not tool.reduces_across_ranks


def gather_state(state: State, comm, fields: bool = True) -> State | None:
    """The whole particle set on rank 0 (the ranks' rows in rank order: writers sort by
    ``id``), with this rank's scalars (equal on every rank); None on the other ranks.
    ``fields=False``: only the scalars and the particle count (a time-series writer).
    Serial: ``state`` itself."""
    if not comm.distributed:
        return state
    if not fields:
        total = int(comm.sum(float(state.n)))
        if not comm.is_root:
            return None
        whole = State(ndim=state.ndim, real=state.real, n=total, box=state.box)
    else:
        gathered = comm.gather_fields(state.fields)
        if not comm.is_root:
            return None
        whole = State(ndim=state.ndim, real=state.real, n=len(gathered["id"]), box=state.box)
        whole.fields = dict(gathered)
    whole.scalars = dict(state.scalars)
    whole.resources = dict(state.resources)
    whole.declarations = dict(state.declarations)
    whole.stop_requested = state.stop_requested
    return whole


def _portable(exc: Exception) -> Exception:
    """The exception itself when it survives pickling (to reach the other ranks), else a
    RuntimeError with its text."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")
