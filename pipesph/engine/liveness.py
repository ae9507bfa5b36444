"""Which outputs of an interaction group nobody reads: the group skips the terms behind them.

A pipeline evaluates the same rates block several times per step (Heun: at t_n, at the
predicted state, and on the analysis copy at t*), and every evaluation carries every term
appended to it: the diagnostic ``nearest`` (min pair distance), a shifting plugin's sums. Most
of those values are overwritten by the next evaluation before any tool reads them. This
module finds them with a backward liveness analysis over the built tree, from the
declarations alone (``inputs()``, ``outputs()``, ``accumulated()``), and tells every
interaction group which of its outputs are dead where it stands; the group then leaves out
the terms whose outputs are all dead (:meth:`InteractionGroup.skip_outputs`). Results do not
change: a skipped value is one no tool reads before it is written again (tested bit for bit).

The analysis is conservative wherever the tree does not say more:

* a write kills (ends the liveness of) a name only when the tool declares
  ``overwrites_outputs = True`` (interaction groups: every output zeroed and summed anew);
  any other write may be partial and keeps the earlier value live;
* a tool with ``reads_all`` (writers, checkpoints, safety checks) reads every name, and
  every name is live at the end of the pipeline (``finish`` hooks, the final checkpoint);
  one with ``reads_all_on_failure_only`` (``check.state``: the whole state only in the
  last good state it saves when it stops the run) reads only what it declares;
* a block other than a plain sequence or a scratch copy may run its body any number of
  times (zero included): its body is iterated to a fixed point, and the reads of its
  observers (which a time loop also runs before the first step) are live at its entry;
* a scratch block (``state.on_copy``) keeps only the fields named in ``keep`` (and its
  tools' ``keeps_from_copy``) and the scalars: its body's other writes die with the copy and kill nothing in the live state; a
  kept field that its body surely overwrites in full (an interaction group outside any loop)
  replaces the live one, whose earlier value dies there.

``[pipeline] skip_unused_terms = false`` turns the skipping off (every term everywhere).
"""
from __future__ import annotations

from .tool import Block, Sequence, Tool, walk
from .variables import Field


def all_names(root: Tool) -> frozenset[str]:
    """Every name any tool of the tree reads or writes."""
    names = set()
    for tool in walk(root):
        after = tool.after_body_inputs() if isinstance(tool, Block) else ()
        names.update(v.name for v in (*tool.inputs(), *tool.outputs(), *tool.accumulated(),
                                      *after))
    return frozenset(names)


def dead_outputs(root: Tool) -> dict[int, set[str]]:
    """``id(group) -> names of its outputs no tool reads before they are written again``,
    for every tool of the tree that declares ``overwrites_outputs`` (an empty set where all
    are read)."""
    universe = all_names(root)
    fields = {v.name for t in walk(root) for v in t.outputs() if isinstance(v, Field)}
    found: dict[int, set[str]] = {}
    _live_in(root, set(universe), _Context(universe, fields, found))
    return found


class _Context:
    def __init__(self, universe, fields, found):
        self.universe, self.fields, self.found = universe, fields, found


def _reads(tool: Tool, ctx: _Context) -> set[str]:
    if tool.reads_all and not tool.reads_all_on_failure_only:
        return set(ctx.universe)
    return {v.name for v in (*tool.inputs(), *tool.accumulated())}


def _kills(tool: Tool) -> set[str]:
    if not tool.overwrites_outputs:
        return set()
    return {v.name for v in tool.outputs()} - {v.name for v in tool.accumulated()}


def _live_in(tool: Tool, live_out: set[str], ctx: _Context) -> set[str]:
    """Names live before ``tool`` runs, given those live after it; records the groups'
    dead outputs on the way (a group reached twice, in a loop, keeps the union of what is
    live at each visit)."""
    if not isinstance(tool, Block) or tool.runs_as_leaf:
        if tool.overwrites_outputs:
            dead = {v.name for v in tool.outputs()} - live_out
            old = ctx.found.get(id(tool))
            ctx.found[id(tool)] = dead if old is None else old & dead
        return (live_out - _kills(tool)) | _reads(tool, ctx)
    own = _reads(tool, ctx)
    if tool.scratch:
        kept = getattr(tool, "kept_fields", None)
        keep = set(kept() if kept is not None else getattr(tool, "keep", ()))
        inside = {n for n in live_out if n not in ctx.fields} | keep
        # a kept field that the body surely overwrites in full replaces the live one
        killed = keep & _surely_overwritten(tool)
        return (live_out - killed) | _body_live_in(tool, inside, ctx) | own
    if type(tool) is Sequence:
        return _body_live_in(tool, live_out, ctx) | own
    after = {v.name for v in tool.after_body_inputs()}
    observers = set().union(*(_reads(c, ctx) for c in tool.body if c.observer))
    exit_live = live_out | after
    loop_live = set(exit_live)
    while True:  # the body may repeat: iterate to a fixed point (sets only grow)
        entry = _body_live_in(tool, loop_live, ctx)
        grown = exit_live | entry | after
        if grown <= loop_live:
            break
        loop_live |= grown
    return loop_live | observers | own


def _surely_overwritten(block: Block) -> set[str]:
    """Names that a block's body overwrites in full every time it runs: the kills of its
    tools and of the plain sequences in it (a loop may not run, a copy's writes die)."""
    out = set()
    for child in block.body:
        if not isinstance(child, Block) or child.runs_as_leaf:
            out |= _kills(child)
        elif type(child) is Sequence:
            out |= _surely_overwritten(child)
    return out


def _body_live_in(block: Block, live_out: set[str], ctx: _Context) -> set[str]:
    live = set(live_out)
    for child in reversed(block.body):
        live = _live_in(child, live, ctx)
    return live
