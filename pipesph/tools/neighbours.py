"""Smoothing-length set-up and the cell-linked-list neighbour search tool."""
from __future__ import annotations

import numpy as np

from ..engine.errors import PipelineError
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, at_least, in_range
from ..neighbours.cell_list import build_cell_list, wrap_periodic


def _too_small(box, support: float) -> str:
    """What is wrong when a periodic side of ``box`` is not longer than twice the kernel
    support [m] (a particle would meet its own image): "" when none is."""
    for axis in np.flatnonzero(box.periodic):
        side = float(box.length[axis])
        if side <= 2.0 * support:
            return (f"the periodic box's {'xyz'[axis]} side, {side:.6g} m, must exceed twice "
                    f"the kernel support, 2 x {support:.6g} = {2.0 * support:.6g} m")
    return ""


class KernelSetup(Tool):
    """Choose the smoothing kernel and set h = h_over_dx * dx and the support radius."""

    name = "sph.kernel"
    reads = ("dx",)
    writes = ("h", "support", "kernel")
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
    reads = ("support",)
    writes = ("r", "neighbours")
    subdivision = Param(int, 2, doc="cells of size support/s, stencil of +-s cells (2 checks "
                        "30% fewer candidate pairs than 1)",
                        check=at_least(1))
    sort = Param(bool, True, doc="reorder particles by cell (needed: segments are contiguous)")

    def configure(self):
        self._s = 0

    def inputs(self):
        """The support; in a distributed run also the halo plan (``parallel.halo_select``)."""
        comm = getattr(self.context, "comm", None)
        if comm is not None and comm.distributed:
            from ..engine.variables import Resource

            return tuple(self.reads) + (Resource("halo_plan"),)
        return tuple(self.reads)

    def validate(self):
        if not self.sort:
            raise ValueError("key 'sort': the fused loop needs particles sorted by cell; "
                             "expected true")

    def check_pipeline(self, root):
        """A periodic box too small for the kernel support is an input error, found here."""
        from ..cases.base import Case
        from ..engine.build import walk

        case = next((t for t in walk(root) if isinstance(t, Case)), None)
        kernel = next((t for t in walk(root) if isinstance(t, KernelSetup)), None)
        if case is None or kernel is None:
            return
        geometry = case.geometry()
        if geometry is None:
            return
        box, dx = geometry
        support = kernel._kernel.support * kernel.h_over_dx * dx
        text = _too_small(box, support)
        if text:
            raise ValueError(f"key 'h_over_dx': {text} (h_over_dx = {kernel.h_over_dx:g}, "
                             f"dx = {dx:.6g} m): lower h_over_dx or put more particles along "
                             f"that axis (case {case.id!r})")

    def _build(self, r, box, support):
        """Cell list with the smallest s >= subdivision whose stencil fits the periodic box."""
        lengths = box.length[box.periodic]
        text = _too_small(box, support)
        if text:
            raise PipelineError(f"{text}: lower h_over_dx or put more particles along that "
                                "axis", tool=self.id, key="h_over_dx")
        s = self._s or self.subdivision
        while True:
            try:
                cl = build_cell_list(r, support, box.periodic, box.lo, box.hi, s)
                self._s = s
                return cl
            except ValueError:
                if not lengths.size or s >= 64:
                    raise
                s += 1

    def run(self, access):
        box = access.box
        r = access["r"]
        plan = access["halo_plan"] if access.comm.distributed else None
        if plan is not None and plan.n_halo:
            self._run_with_halo(access, r, box, plan)
            return
        if box.periodic.any():
            wrap_periodic(r, box.periodic, box.lo, box.hi)
        cl = self._build(r, box, access["support"])
        if not cl.is_identity:
            access.reorder(cl.order)
        if plan is not None:  # no peer needs anything here: the serial search, as is
            from ..parallel.halo import HaloNeighbours

            plan.attach_order(cl.order, r.shape[0])
            cl = HaloNeighbours(cl, plan)
        access["neighbours"] = cl

    def _run_with_halo(self, access, r, box, plan):
        """The cell list of this rank's particles and the peers' halo rows
        (:mod:`pipesph.parallel.halo`); the owned rows are sorted among themselves."""
        import numpy as np

        from ..parallel.halo import HaloNeighbours

        n = r.shape[0]
        combined = np.concatenate([r, plan.values["r"].astype(r.dtype)])
        if box.periodic.any():
            wrap_periodic(combined, box.periodic, box.lo, box.hi)
        cl = self._build(combined, box, access["support"])
        r[...] = combined[:n]
        plan.values["r"] = combined[n:]
        perm = plan.attach_order(cl.order, n)
        if not np.array_equal(perm, np.arange(n)):
            access.reorder(perm)
        access["neighbours"] = HaloNeighbours(cl, plan)
