"""Pointwise WC-SPH rates from the group sums (spec Eqs. 1-2)."""
from __future__ import annotations

import numba
import numpy as np

from ..engine.standard import resolve
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative
from ..physics.gravity import gravity_at


def gravity_param() -> Param:
    """The ``gravity`` parameter of the tools that take one [m s-2]."""
    return Param(list, [], item_type=float, units="m s-2", doc="gravity vector (empty: none)")


def gravity_ramp_param() -> Param:
    """The ``gravity_ramp`` parameter [s] of the tools that take ``gravity``."""
    return Param(float, 0.0, units="s", check=non_negative,
                 doc="gravity switched on smoothly over this time (Adami et al. 2012 Eq. 13; "
                     "0: at once)")


def check_gravity(tool) -> None:
    """``gravity`` has one component per dimension (ValueError naming the key)."""
    if tool.gravity and len(tool.gravity) != tool.context.ndim:
        raise ValueError(f"key 'gravity': expected {tool.context.ndim} components, got "
                         f"{len(tool.gravity)}")


def gravity_vector(gravity: list, ndim: int, real, t: float = 0.0,
                   t_ramp: float = 0.0) -> np.ndarray:
    """g(t) as an (ndim,) array of dtype ``real`` [m s-2] (zeros when ``gravity`` is empty);
    the ramp of :mod:`pipesph.physics.gravity` when ``t_ramp`` > 0."""
    return gravity_at(gravity, t, t_ramp, ndim, real)


@numba.njit(cache=True)
def wcsph_rates(rho, p, div_u, grad_p, grad_gamma, lap_u, k, mu, g, drho_dt, du_dt):
    """drho/dt = -rho div u;  du/dt = -(grad p + k p grad gamma)/rho + mu/rho lap u + g.

    rho, p, div_u, drho_dt: (N,); grad_p, grad_gamma, lap_u, du_dt: (N, d); g: (d,).
    ``lap_u`` is ignored when mu == 0 (pass any (N, d) array).
    """
    n, d = du_dt.shape
    for i in range(n):
        drho_dt[i] = -rho[i] * div_u[i]
        inv = 1.0 / rho[i]
        for a in range(d):
            acc = -(grad_p[i, a] + k * p[i] * grad_gamma[i, a]) * inv + g[a]
            if mu != 0.0:
                acc += mu * inv * lap_u[i, a]
            du_dt[i, a] = acc


class WCSPHRates(Tool):
    """Continuity and momentum rates: drho/dt = -rho <div u>,
    du/dt = -(<grad p> + k p <grad gamma>)/rho + (mu/rho) <lap u> + g.

    k = 2 gives the symmetric pressure gradient (the paper's choice), k = 0 the antisymmetric
    one. Reads ``lap_u`` only when ``nu > 0``: an inviscid pipeline runs no viscosity code.
    """

    name = "sph.rates"
    writes = ("drho_dt", "du_dt", "rate_evaluations")
    counters = ("rate_evaluations",)  # counts calls: the same on every rank
    k = Param(float, 2.0, doc="weight of the p grad(gamma) term")
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity (mu = nu rho0)",
               check=non_negative)
    gravity = gravity_param()
    gravity_ramp = gravity_ramp_param()

    def validate(self):
        check_gravity(self)

    def check_pipeline(self, root):
        """Gravity in a box periodic along every axis with no wall tool: a warning (the fluid
        free-falls forever; intended only for a driven periodic flow)."""
        if not any(self.gravity):
            return
        from ..cases.base import Case
        from ..engine.build import walk

        tools = list(walk(root))
        case = next((t for t in tools if isinstance(t, Case)), None)
        geometry = case.geometry() if case is not None else None
        if geometry is None or not bool(geometry[0].periodic.all()):
            return
        if any(getattr(t, "name", "").startswith("walls.") for t in tools):
            return
        where = f"{self.source}: " if getattr(self, "source", None) else ""
        line = (f"{where}key 'gravity': {list(self.gravity)} in a box periodic along every "
                "axis, without walls: the whole fluid accelerates without bound; expected "
                "walls (pipesph_walls:walls.toml) or an empty gravity")
        lines = self.context.document.setdefault("warnings", [])
        if line not in lines:  # one line for all the rates tools of the pipeline
            lines.append(line)

    def inputs(self):
        viscous = ("lap_u", "rho0") if self.nu > 0 else ()
        ramp = ("t",) if self.gravity and self.gravity_ramp > 0 else ()
        return resolve(("rho", "p", "div_u", "grad_p", "grad_gamma") + viscous + ramp)

    def run(self, access):
        real = access.real
        t = float(access["t"]) if self.gravity and self.gravity_ramp > 0 else 0.0
        g = gravity_vector(self.gravity, access.ndim, real, t, self.gravity_ramp)
        grad_p = access["grad_p"]
        lap = access["lap_u"] if self.nu > 0 else grad_p
        wcsph_rates(access["rho"], access["p"], access["div_u"], grad_p, access["grad_gamma"],
                    lap, real.type(self.k),
                    real.type(self.nu * (access["rho0"] if self.nu > 0 else 1.0)), g,
                    access["drho_dt"], access["du_dt"])
        access["rate_evaluations"] = access.get("rate_evaluations", 0) + 1
