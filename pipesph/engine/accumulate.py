"""The ``accumulate`` intent: tools and pair terms that add into a field another tool writes.

* A tool lists fields it adds into in ``accumulates`` (``drho_dt += ...``): it needs the
  field written before it and may modify it in place.
* A pair term maps a target field to one of its own outputs in ``adds_to``
  (``{"drho_dt": "delta_rho"}``): the build inserts an :class:`AddInto` tool right after the
  tool that writes the target, later in the same block as the term's interaction group
  (``sph.rates`` after ``sums``), so the term needs no tool of its own for it.

Order, checked before the run (:func:`check_partial_sums`): the writer, then every
accumulator, then the readers. A tool that reads the field between its writer and an
accumulator would see a partial sum: that is an error naming both tools.
"""
from __future__ import annotations

from .errors import PipelineError
from .tool import Block, PairTerm, Tool, leaves, walk
from .tool_parameters import Param


class AddInto(Tool):
    """dst += src for two fields of one shape (inserted by the build for ``adds_to``)."""

    name = "engine.add_into"
    src = Param(str, doc="field added")
    dst = Param(str, doc="field added into")

    def configure(self):
        self._src = self._dst = None

    def inputs(self):
        return (self._src,) if self._src is not None else ()

    def accumulated(self):
        return (self._dst,) if self._dst is not None else ()

    def run(self, access):
        dst = access[self.dst]
        dst += access[self.src]


def insert_adds(parent: Block, ctx) -> None:
    """For every pair term with ``adds_to`` inside ``parent``'s tree, insert the AddInto tool
    after the first later sibling of its group that writes the target."""
    for child in list(parent.body):
        if isinstance(child, Block) and not child.runs_as_leaf:
            insert_adds(child, ctx)
    for group in [c for c in parent.body if isinstance(c, Block) and c.runs_as_leaf]:
        for term in group.body:
            if not isinstance(term, PairTerm):
                continue
            own = {v.name: v for v in term.outputs()}
            for dst, src in getattr(term, "adds_to", {}).items():
                if src not in own:
                    raise PipelineError(f"adds_to maps {dst!r} to {src!r}, which the term does "
                                        f"not write (it writes {sorted(own)})",
                                        file=getattr(term, "source", None), tool=term.id,
                                        key="adds_to")
                start = parent.body.index(group) + 1
                at, target = None, None
                for k in range(start, len(parent.body)):
                    target = next((v for t in walk(parent.body[k]) for v in t.outputs()
                                   if v.name == dst), None)
                    if target is not None:
                        at = k
                        break
                if at is None:
                    raise PipelineError(f"adds its {src!r} to {dst!r}, but no tool after the "
                                        f"group {group.id!r} in the same block writes {dst!r}",
                                        file=getattr(term, "source", None), tool=term.id,
                                        key="adds_to")
                tool = AddInto(f"{group.id}_{term.id.rsplit('.', 1)[-1]}_into_{dst}",
                               {"src": src, "dst": dst}, ctx)
                tool._src, tool._dst = own[src], target
                tool.source = getattr(term, "source", None)
                parent.body.insert(at + 1, tool)


def check_partial_sums(root: Block) -> None:
    """No tool reads a field between the field's writer and one of its accumulators."""
    sequence = leaves(root)
    for j, acc in enumerate(sequence):
        for var in acc.accumulated():
            last_writer = None
            for i in range(j - 1, -1, -1):
                t = sequence[i]
                if var.name in {v.name for v in t.outputs()} and var.name not in \
                        {v.name for v in t.accumulated()}:
                    last_writer = i
                    break
            if last_writer is None:
                continue
            for i in range(last_writer + 1, j):
                reader = sequence[i]
                if var.name in {v.name for v in reader.inputs()} and var.name not in \
                        {v.name for v in reader.accumulated()}:
                    raise PipelineError(
                        f"reads {var.name!r} after {sequence[last_writer].id!r} writes it but "
                        f"before {acc.id!r} adds to it: it would see a partial sum (move it "
                        f"after {acc.id!r})", file=getattr(reader, "source", None),
                        tool=reader.id, key=var.name)
