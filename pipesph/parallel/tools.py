"""The pipeline tools of a distributed run (``pipesph tools`` lists them under ``parallel.``).

:mod:`pipesph.parallel.distribute` places them in a built pipeline; a pipeline file never
names them. In a serial run none of them exists.

- ``parallel.decompose`` -- after the case (and on resume, after the checkpoint is read):
  every rank holds the whole particle set, computes the same RCB regions and keeps its own.
- ``parallel.migrate`` -- first in every time step: particles that left their rank's region
  go to the rank that owns their position; the regions are recomputed when the particle
  counts' imbalance passes ``rebalance_above``.
- ``parallel.halo_select`` -- before every neighbour search: which particles each peer needs
  (within the support of its particles), with their positions.
- ``parallel.halo`` -- before every neighbour group: the fields that group reads, for the
  peers' halo rows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..engine.tool import Tool
from ..engine.tool_parameters import Param
from ..engine.variables import Resource, Scalar
from ..tools.output import wrapped_positions
from .decomposition import Regions, bisect
from .halo import select

DECOMPOSITION = Resource("decomposition", doc="the RCB regions of a distributed run and this "
                                              "process's rank")
HALO_PLAN = Resource("halo_plan", doc="the particles each peer needs for the next neighbour "
                                      "search, with their positions")


@dataclass
class Decomposition:
    """The regions of every rank and the counters the run reports."""

    regions: Regions
    rank: int
    rebalances: int = 0

    @property
    def centre(self) -> np.ndarray:
        """Centre of this rank's region (finite: open sides count as 0)."""
        lo, hi = self.regions.lo[self.rank], self.regions.hi[self.rank]
        both = np.isfinite(lo) & np.isfinite(hi)
        return np.where(both, 0.5 * (np.where(both, lo, 0) + np.where(both, hi, 0)), 0.0)


class Decompose(Tool):
    """Split the particles among the ranks by recursive coordinate bisection (equal counts);
    each rank keeps the particles of its region."""

    name = "parallel.decompose"
    redistributes_particles = True
    reads = ("r",)
    writes = (DECOMPOSITION,)

    def run(self, a):
        comm = a.comm
        from ..engine.comm import SERIAL

        r = np.asarray(wrapped_positions(a["r"], a.box), dtype=np.float64)
        regions = bisect(SERIAL, r, a.box, size=comm.size)  # same on every rank
        owner = regions.owner(r)
        counts = np.bincount(owner, minlength=comm.size)
        if counts.min() == 0:  # the same on every rank: every rank raises it
            from ..engine.errors import PipelineError

            raise PipelineError(f"the case has {a.n} particles, too few to give each of the "
                                f"{comm.size} ranks some (RCB gave {counts.tolist()}): run on "
                                "fewer ranks or raise the resolution", tool=self.id)
        mine = np.flatnonzero(owner == comm.rank)
        a.redistribute(mine)
        a["decomposition"] = Decomposition(regions=regions, rank=comm.rank)


class Migrate(Tool):
    """Send the particles that left this rank's region to their new owner; recompute the
    regions when max/mean of the particle counts exceeds ``rebalance_above``."""

    name = "parallel.migrate"
    redistributes_particles = True
    reads = ("r", DECOMPOSITION)
    writes = (Scalar("migrated", units="1", dtype="int64",
                     doc="particles that changed rank at the start of the step"),
              Scalar("rebalances", units="1", dtype="int64",
                     doc="new decompositions so far (the counts' imbalance passed the limit)"),
              Scalar("imbalance", units="1",
                     doc="largest particle count of a rank over the mean, before the step"))
    reduces_across_ranks = True
    rebalance_above = Param(float, 1.2, doc="max / mean particle count that triggers a new "
                                            "decomposition (the counts' imbalance)",
                            check=lambda v: None if v >= 1.0 else "a value >= 1")

    def run(self, a):
        dec = a["decomposition"]
        comm = a.comm
        counts = comm.allgather(a.n)
        imbalance = max(counts) / max(sum(counts) / len(counts), 1e-300)
        a["imbalance"] = float(imbalance)
        a["migrated"] = 0
        r = np.asarray(wrapped_positions(a["r"], a.box), dtype=np.float64)
        if imbalance > self.rebalance_above:
            dec.regions = bisect(comm, r, a.box)
            dec.rebalances += 1
        a["rebalances"] = dec.rebalances
        owner = dec.regions.owner(r)
        leaving = owner != comm.rank
        outgoing = [None] * comm.size
        if leaving.any():
            for k in np.unique(owner[leaving]):
                outgoing[k] = a.fields_of_rows(np.flatnonzero(owner == k))
        incoming = [p for p in comm.comm.alltoall(outgoing) if p is not None]
        n_moved = comm.sum(float(leaving.sum()))
        if n_moved == 0:
            return
        merged = ({k: np.concatenate([p[k] for p in incoming]) for k in incoming[0]}
                  if incoming else None)
        a.redistribute(np.flatnonzero(~leaving), merged)
        a["migrated"] = int(n_moved)


class HaloSelect(Tool):
    """Which of this rank's particles each peer needs for the next neighbour search (within
    the kernel support of the peer's particles), and their positions."""

    name = "parallel.halo_select"
    reads = ("r", "support", DECOMPOSITION)
    writes = (HALO_PLAN, Scalar("halo_rows", units="1", dtype="int64",
                                doc="halo rows of every rank together, at the last search"))
    reduces_across_ranks = True

    def run(self, a):
        dec = a["decomposition"]
        plan = select(a.comm, a["r"], a.box, float(a["support"]), dec.centre)
        plan.exchange({"r": a["r"]})
        a["halo_plan"] = plan
        a["halo_rows"] = int(a.comm.sum(float(plan.n_halo)))


class HaloExchange(Tool):
    """Copy the fields the next neighbour group reads into its halo rows (one message per
    peer); ``fields`` is derived from the group's declared reads."""

    name = "parallel.halo"
    reads = ("neighbours",)
    fields = Param(list, [], item_type=str, doc="fields the next neighbour group reads")

    def inputs(self):
        from ..engine.standard import STANDARD
        from ..engine.variables import Field

        declared = getattr(self, "_declared", None) or {}
        return tuple(self.reads) + tuple(declared.get(f) or STANDARD.get(f) or Field(f)
                                         for f in self.fields)

    def run(self, a):
        halo = getattr(a["neighbours"], "halo", None)
        if halo is None:
            raise RuntimeError("parallel.halo ran after a neighbour search without a halo")
        halo.exchange({f: a[f] for f in self.fields})
