"""A block whose body runs on a scratch copy of the state: the live particles never move."""
from __future__ import annotations

from ..engine.tool import Block, walk
from ..engine.tool_parameters import Param


class OnCopy(Block):
    """Run the body on a copy of the state, then keep every scalar it wrote, the fields
    listed in ``keep`` and those its tools declare in ``keeps_from_copy`` (in the live
    particle order).

    The energy analysis uses it: it moves the copy to the extended midpoint t*, evaluates the
    rates there and books the balance, while the live state stays at t_{n+1} (no restore, no
    second pressure evaluation). Copied in: only the fields the body reads.
    """

    name = "state.on_copy"
    scratch = True
    keep = Param(list, [], item_type=str, doc="fields the body writes that the live state keeps")

    def kept_fields(self) -> tuple[str, ...]:
        """``keep`` and the body's ``keeps_from_copy`` names, each once, in that order."""
        names = list(self.keep)
        for tool in (t for child in self.body for t in walk(child)):
            names += [getattr(v, "name", v) for v in tool.keeps_from_copy]
        return tuple(dict.fromkeys(names))

    def run_block(self, access, run_body):
        access.run_on_copy(self.kept_fields())
