"""Base class of case tools: they create the particle set and its domain box."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..engine.state import Box
from ..engine.tool import Tool
from ..engine.tool_parameters import Param

CASE_FIELDS = ("r", "u", "rho", "m", "id", "rho_dev", "dx", "rho0", "kind", "t")


@dataclass
class ParticleSet:
    """Arrays of a generated case: r, u (N, d), rho, m (N,), spacing dx and the box; ``kind``
    (N,) int (0 fluid, 1 wall: :data:`pipesph.engine.standard.KINDS`; None: all fluid)."""

    r: np.ndarray
    u: np.ndarray
    rho: np.ndarray
    m: np.ndarray
    dx: float
    box: Box
    rho0: float = 1.0
    rho_dev: np.ndarray | None = None  # rho - rho0 when known more precisely than rho
    kind: np.ndarray | None = None


class Case(Tool):
    """A tool that creates the particles. Subclasses implement :meth:`generate`."""

    creates_particles = True
    writes = CASE_FIELDS
    perturbation = Param(float, 0.0, doc="random displacement of every particle, fraction of dx",
                         check=lambda v: None if 0 <= v < 0.5 else "a value in [0, 0.5)")
    seed = Param(int, 0, doc="random seed of the perturbation",
                 check=lambda v: None if v >= 0 else "a value >= 0")

    def generate(self, ndim: int) -> ParticleSet:  # pragma: no cover - abstract
        raise NotImplementedError

    def geometry(self) -> tuple[Box, float] | None:
        """(box, dx) without generating particles, for checks before the run (None: unknown)."""
        return None

    def run(self, access):
        ps = self.generate(access.ndim)
        if self.perturbation > 0:  # the fluid only: walls keep their lattice
            rng = np.random.default_rng(self.seed)
            shift = rng.uniform(-1.0, 1.0, ps.r.shape) * self.perturbation * ps.dx
            if ps.kind is not None:
                shift[np.asarray(ps.kind) != 0] = 0.0
            ps.r = ps.r + shift
            per = ps.box.periodic
            ps.r[:, per] = ps.box.lo[per] + np.mod(ps.r[:, per] - ps.box.lo[per],
                                                   ps.box.length[per])
        n = ps.r.shape[0]
        access.create_particles(n, ps.box)
        for name in ("r", "u", "rho", "m"):
            access[name] = getattr(ps, name)
        access["id"] = np.arange(n)
        access["kind"] = (np.zeros(n, dtype=np.int32) if ps.kind is None
                          else np.asarray(ps.kind, dtype=np.int32))
        access["rho_dev"] = ps.rho_dev if ps.rho_dev is not None else ps.rho - ps.rho0
        access["dx"] = float(ps.dx)
        access["t"] = 0.0  # the initial state is at t = 0 (tools before the time loop read it)
        access["rho0"] = float(ps.rho0)


def lattice(counts, dx: float, origin) -> np.ndarray:
    """Cell-centred lattice: counts (d,) ints, spacing dx, lower corner origin -> (N, d)."""
    axes = [origin[a] + (np.arange(c) + 0.5) * dx for a, c in enumerate(counts)]
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)
