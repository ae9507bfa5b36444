"""A block whose body runs on a scratch copy of the state: the live particles never move."""
from __future__ import annotations

from ..engine.tool import Block
from ..engine.tool_parameters import Param


class OnCopy(Block):
    """Run the body on a copy of the state, then keep every scalar it wrote and the fields
    listed in ``keep`` (in the live particle order).

    The energy analysis uses it: it moves the copy to the extended midpoint t*, evaluates the
    rates there and books the balance, while the live state stays at t_{n+1} (no restore, no
    second pressure evaluation). Copied in: only the fields the body reads.
    """

    name = "state.on_copy"
    scratch = True
    keep = Param(list, [], item_type=str, doc="fields the body writes that the live state keeps")

    def run_block(self, access, run_body):
        access.run_on_copy(tuple(self.keep))
