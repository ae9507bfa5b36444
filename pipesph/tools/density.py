"""Density re-initialisation: the density the particle positions imply replaces the
integrated one, and the change of E_c is booked.

The continuity equation does not keep sum_i m_i / rho_i equal to the fluid's volume once
the particles are disordered (and particle shifting moves them without correcting rho): in
the 3-D Taylor-Green vortex the mean density rises by 2-4% and E_c takes kinetic energy
(docs/three_d.md). Every ``every`` steps (a ``loop.every`` block with a neighbour search and
``term.summation_density``, as in ``pipesph:modifiers/density_reinit.toml``) this tool sets
rho_i = sum_j m_j W_ij (Colagrossi & Landrini 2003 re-initialise by a corrected summation
every 20-30 steps; the plain summation here is exact in the bulk and truncated within the
kernel support of a free surface, where rows with Shepard gamma_i < ``gamma_min`` keep their
density). ``normalise = "lattice"`` (default) divides by the kernel's sum over the case's
initial lattice, dx^d sum_k W(|k| dx) (1.0012 for the Wendland quintic at h/dx = 2 in 2-D),
so a particle of a regular lattice gets rho0 to round-off. ``mode = "mean"`` (the
modifier's default) moves every row's density by one constant instead, so that their mean
is the summation's: it removes the uniform drift and keeps the integrated field, whose
particle-to-particle pattern is smoother than the summation's on a disordered set (in the
3-D vortex the row-by-row replacement started acoustic waves that lifted E_k above E_k(0)).

Energy: E_c = sum m e(rho) changes; the change is booked as ``dE_reinit`` [J] (this step's,
0 at the steps between re-initialisations, seen from the next energy record on, as the
shifting plugin's ``dE_shift``) and its running
sum ``E_reinit``, so E_total(t_n) - E_total(0) = E_reinit(t_{n-1}) + the other terms.
"""
from __future__ import annotations

import math

import numpy as np

from ..engine.standard import resolve
from ..engine.tool import Block, Tool
from ..engine.tool_parameters import Param, at_least, non_negative
from ..engine.variables import Scalar
from ..physics.pair_terms import RHO_SUM
from .analysis import internal_energy_of_deviation
from .control import Every

DE_REINIT = Scalar("dE_reinit", units="J",
                   doc="energy the density re-initialisation of this step added (E_c)")
E_REINIT = Scalar("E_reinit", units="J", doc="running sum of dE_reinit")
N_REINIT = Scalar("n_reinit", units="1", dtype="int64",
                  doc="particles whose density the last re-initialisation replaced")


def lattice_sum(kernel, h: float, dx: float, ndim: int) -> float:
    """dx^d sum_k W(|k| dx, h) over the integer lattice points k within the support [1]."""
    reach = int(np.ceil(kernel.support_radius(h) / dx))
    k = np.arange(-reach, reach + 1, dtype=np.float64)
    grid = np.meshgrid(*([k] * ndim), indexing="ij")
    r = dx * np.sqrt(sum(g * g for g in grid)).ravel()
    return float(dx**ndim * np.sum(kernel.value(r, h, ndim)))


class DensityReinitialisation(Tool):
    """rho_i = rho_sum_i = sum_j m_j W_ij (over the lattice sum, ``normalise``), or the mean
    drift alone (``mode = "mean"``), on the fluid rows with gamma_i >= ``gamma_min``;
    books the change of E_c = sum m e(rho) (linear EOS with ``c0``, ``p0``) as ``dE_reinit``
    and ``E_reinit`` [J]."""

    name = "density.reinitialise"
    kinds = ("fluid",)
    reduces_across_ranks = True
    c0 = Param(float, units="m s-1", doc="speed of sound of the linear EOS (E_c)")
    p0 = Param(float, 0.0, units="Pa", doc="background pressure of the linear EOS (E_c)")
    mode = Param(str, "field", choices=("field", "mean"),
                 doc="'field': rho_i <- rho_sum_i; 'mean': every row's rho moves by one "
                     "constant, so that their mean is rho_sum's (removes a uniform drift "
                     "without the summation's particle-to-particle noise)")
    normalise = Param(str, "lattice", choices=("lattice", "none"),
                      doc="'lattice': divide rho_sum by the kernel's sum over the initial "
                          "lattice of spacing dx (a regular lattice then gets rho0); 'none'")
    every = Param(int, 1, doc="re-initialise at the steps that are multiples of this (those "
                              "whose rho_sum a loop.every block computed: checked at load); "
                              "at the others only set dE_reinit = 0", check=at_least(1))
    gamma_min = Param(float, 0.0, doc="rows with a Shepard factor below this keep their "
                                      "density (0: every fluid row; needs term.shepard)",
                      check=non_negative)

    def inputs(self):
        base = ("m", "kind", "rho0", RHO_SUM, "rho", "rho_dev", "kernel", "h", "dx", "step")
        if self.gamma_min > 0.0:
            base += ("gamma",)
        return tuple(resolve(base, owner=self.name))

    def outputs(self):
        return tuple(resolve(("rho", "rho_dev", DE_REINIT, E_REINIT, N_REINIT),
                             owner=self.name))

    def check_pipeline(self, root):
        """rho_sum must be fresh at every step this tool re-initialises: a tool writing it runs
        at the multiples of the lcm of its enclosing ``loop.every`` periods, which must divide
        ``every`` (else the step would read an older step's rho_sum)."""
        periods = sorted({period for tool, period in _enclosing_periods(root)
                          if tool is not self
                          and any(v.name == "rho_sum" for v in tool.outputs())})
        if periods and not any(self.every % period == 0 for period in periods):
            raise ValueError(f"key 'every': tool {self.id!r} re-initialises every {self.every} "
                             f"steps, but rho_sum is computed every {periods[0]} steps (its "
                             "loop.every block): expected every to be a multiple of the "
                             "block's (the modifier sets both from reinit_every)")

    def setup(self, state):
        for name in ("dE_reinit", "E_reinit", "n_reinit"):
            state.scalars.setdefault(name, 0)

    def run(self, a):
        if int(a["step"]) % self.every:  # no re-initialisation at this step
            a["dE_reinit"] = 0.0
            return
        rows = a["kind"] == 0
        if self.gamma_min > 0.0:
            rows &= a["gamma"] >= self.gamma_min
        rho0 = float(a["rho0"])
        m = np.asarray(a["m"], dtype=np.float64)[rows]
        old = np.asarray(a["rho_dev"], dtype=np.float64)[rows]
        scale = 1.0 / lattice_sum(a["kernel"], float(a["h"]), float(a["dx"]), a.ndim) \
            if self.normalise == "lattice" else 1.0
        rho_new = np.asarray(a["rho_sum"], dtype=np.float64)[rows] * scale
        if self.mode == "mean":  # one constant for every row (across ranks)
            total, target, count = a.comm.sum(float(old.sum()),
                                              float(rho_new.sum() - rho0 * len(old)),
                                              float(len(old)))
            shift = (target - total) / count if count else 0.0
            rho_new = rho0 + old + shift
        new = rho_new - rho0
        d_energy = float(np.sum(m * (internal_energy_of_deviation(new, rho0, self.c0, self.p0)
                                     - internal_energy_of_deviation(old, rho0, self.c0,
                                                                    self.p0))))
        a["rho_dev"][rows] = new
        a["rho"][rows] = rho_new
        d_energy, count = a.comm.sum(d_energy, float(np.count_nonzero(rows)))
        a["dE_reinit"] = d_energy
        a["E_reinit"] = float(a.get("E_reinit", 0.0)) + d_energy
        a["n_reinit"] = int(count)


def _enclosing_periods(tool, period: int = 1):
    """(tool, period) for ``tool`` and every tool nested in it: the period [steps] at which
    the enclosing ``loop.every`` blocks let it run (the lcm of theirs; 1 outside any)."""
    if isinstance(tool, Every):
        period = math.lcm(period, tool.every)
    yield tool, period
    if isinstance(tool, Block):
        for child in tool.body:
            yield from _enclosing_periods(child, period)
