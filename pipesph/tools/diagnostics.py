"""Particle-distribution diagnostics, recorded in series.nc for every run."""
from __future__ import annotations

import warnings

import numpy as np

from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative

#: the modifier that keeps the particles evenly spread
SHIFTING = "--with pipesph_shifting:shifting.toml"


class ClumpingWarning(UserWarning):
    """The particles clump: the closest pair came nearer than a fraction of dx."""


class MinPairDistance(Tool):
    """``min_pair_distance = min_i r_min_i / dx`` (dimensionless): the closest two particles,
    over the initial spacing. Clumping (the tensile instability, pairing) shows as this number
    falling towards 0; a lattice has 1.

    ``r_min`` comes from ``term.nearest_neighbour`` in the rates' interaction group (same
    neighbour loop, no extra pass), so the value belongs to the step's last rate evaluation
    of the live state (t_n for Euler, the predicted state for Heun, the last midpoint iterate
    for the implicit midpoint). Also runs once at the start of the time loop (the initial
    evaluation). Particles without a neighbour inside the support are not counted; with none
    at all the value is inf. The first time the value drops below ``warn_below`` in a run, a
    :class:`ClumpingWarning` (stderr) names the time and step the tool sees (the step's start
    where it runs before ``time.advance``) and suggests the shifting modifier.
    """

    name = "diagnostic.min_pair_distance"
    observer = True
    reduction = True
    reduces_across_ranks = True
    reads = ("r_min", "dx", "t", "step")
    writes = ("min_pair_distance",)
    #: a resume may change the threshold: it changes no result
    resume_safe = ("warn_below",)
    warn_below = Param(float, 0.3, units="1",
                       doc="warn once when min_pair_distance first drops below this (0: never)",
                       check=non_negative)

    def configure(self):
        self._warned = False  # once per run: a run builds its tools anew
        self._shifting = False

    def check_pipeline(self, root):
        """Note whether the pipeline shifts particles already (the warning's advice)."""
        from ..engine.tool import walk

        self._shifting = any(t.name.startswith("shifting.") for t in walk(root))

    def run(self, access):
        if not access.has("r_min"):  # a state handed in without a rate evaluation yet
            access["min_pair_distance"] = float("nan")
            return
        r_min = access["r_min"]
        value = float(np.min(r_min)) / access["dx"] if len(r_min) else float("inf")
        value = access.comm.min(value)
        access["min_pair_distance"] = value
        if value < self.warn_below and not self._warned:
            self._warned = True
            advice = ("the pipeline shifts particles already: a larger shift_strength or a "
                      "smaller time step may help" if self._shifting else
                      f"particle shifting keeps them evenly spread: {SHIFTING}")
            warnings.warn(
                f"particles clump: min_pair_distance = {value:.3g} dx, below {self.warn_below:g} "
                f"dx for the first time at t = {access['t']:.6g} s (step {access['step']}); "
                f"{advice}", ClumpingWarning, stacklevel=1)  # the tool: no caller to blame
