"""Fixed time step from the Courant number Co = c0 dt / dx, with an optional viscous limit."""
from __future__ import annotations

from ..engine.standard import resolve
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative, positive
from ..engine.variables import Scalar


class CourantTimeStep(Tool):
    """dt = Co dx / c0 (the paper's definition); with nu > 0 also dt <= viscous_factor h^2/nu."""

    name = "dt.courant"
    courant = Param(float, units="1", doc="Courant number Co = c0 dt / dx", check=positive)
    c0 = Param(float, units="m s-1", doc="numerical speed of sound", check=positive)
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity for the viscous limit",
               check=non_negative)
    viscous_factor = Param(float, 0.125, doc="dt <= factor h^2 / nu (0: no viscous limit)",
                           check=non_negative)

    def inputs(self):
        return resolve(("dx", "h") if self.nu > 0 and self.viscous_factor > 0 else ("dx",))

    def outputs(self):
        return resolve(("dt",)) + (Scalar("courant", units="1", doc="Courant number of the run"),)

    def run(self, access):
        dt = self.courant * access["dx"] / self.c0
        if self.nu > 0 and self.viscous_factor > 0:
            dt = min(dt, self.viscous_factor * access["h"] ** 2 / self.nu)
        access["dt"] = dt
        access["courant"] = self.c0 * dt / access["dx"]
