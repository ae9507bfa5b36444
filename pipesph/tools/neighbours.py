"""Smoothing-length set-up and the cell-linked-list neighbour search tool."""
from __future__ import annotations

import numpy as np

from ..engine.errors import PipelineError
from ..engine.params import Param, at_least, in_range
from ..engine.tool import Tool
from ..engine.variables import Scalar
from ..neighbours.cell_list import build_cell_list, wrap_periodic
from .interactions import H, KERNEL, NEIGHBOURS, POSITION

DX = Scalar("dx", units="m", doc="initial particle spacing")
SUPPORT = Scalar("support", units="m", doc="kernel support radius")


class KernelSetup(Tool):
    """Choose the smoothing kernel and set h = h_over_dx * dx and the support radius."""

    name = "sph.kernel"
    reads = (DX,)
    writes = (H, SUPPORT, KERNEL)
    kernel = Param(str, "wendland_quintic", doc="kernel name (registered by a plugin)")
    h_over_dx = Param(float, 2.0, doc="smoothing length over particle spacing",
                      check=in_range(0.5, 8.0))

    def validate(self):
        try:
            self._kernel = self.context.registry.kernel(self.kernel)
        except KeyError as exc:
            raise ValueError(f"key 'kernel': {exc.args[0]}") from None
        self._kernel.norm(self.context.ndim)  # raises for an unsupported dimension

    def run(self, access):
        h = self.h_over_dx * access["dx"]
        access["h"] = h
        access["support"] = self._kernel.support * h
        access["kernel"] = self._kernel


class CellListSearch(Tool):
    """Cell-linked list of the current positions; wraps periodic axes and sorts particles by cell.

    Rebuilt on every call (positions change in every stage). Particles are reordered by cell
    for memory locality, so every particle field is permuted (the field ``id`` keeps the
    original numbering). Particles far away (spray) or non-finite never crash the search.
    """

    name = "neighbours.cell_list"
    reorders_particles = True
    reads = (SUPPORT,)
    writes = (POSITION, NEIGHBOURS)
    subdivision = Param(int, 1, doc="cells of size support/s, stencil of +-s cells",
                        check=at_least(1))
    sort = Param(bool, True, doc="reorder particles by cell (needed: segments are contiguous)")

    def validate(self):
        if not self.sort:
            raise ValueError("key 'sort': the fused loop needs particles sorted by cell; "
                             "expected true")

    def _subdivision(self, box, support) -> int:
        """Smallest s >= subdivision whose stencil fits every periodic axis (ncell >= 2s+1)."""
        lengths = box.length[box.periodic]
        if lengths.size == 0:
            return self.subdivision
        shortest = float(lengths.min())
        if shortest <= 2.0 * support:
            raise PipelineError(f"periodic box side {shortest:.6g} m must exceed twice the "
                                f"kernel support {support:.6g} m: lower h_over_dx or raise nx",
                                tool=self.id, key="h_over_dx")
        s = self.subdivision
        while int(np.floor(shortest * s / support * (1 + 1e-12))) < 2 * s + 1:
            s += 1
        return s

    def run(self, access):
        state, box = access.state, access.box
        r = access["r"]
        if box.periodic.any():
            wrap_periodic(r, box.periodic, box.lo, box.hi)
        support = access["support"]
        cl = build_cell_list(r, support, box.periodic, box.lo, box.hi,
                             self._subdivision(box, support))
        if not cl.is_identity:
            state.reorder(cl.order)
        access["neighbours"] = cl
