"""Pointwise WC-SPH rates from the group sums (spec Eqs. 1-2)."""
from __future__ import annotations

import numba
import numpy as np

from ..engine.standard import std
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative
from ..physics.pair_terms import DENSITY, LAPLACIAN, PRESSURE

GRAD_P = std("grad_p")
GRAD_GAMMA = std("grad_gamma")
DIV_U = std("div_u")
DU_DT = std("du_dt")
RHO0 = std("rho0")
DRHO_DT = std("drho_dt")
EVALUATIONS = std("rate_evaluations")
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
    k = Param(float, 2.0, doc="weight of the p grad(gamma) term")
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity (mu = nu rho0)",
               check=non_negative)
    gravity = Param(list, [], item_type=float, units="m s-2",
                    doc="gravity vector (empty: none)")

    def validate(self):
        if self.gravity and len(self.gravity) != self.context.ndim:
            raise ValueError(f"key 'gravity': expected {self.context.ndim} components, got "
                             f"{len(self.gravity)}")

    def inputs(self):
        base = (DENSITY, PRESSURE, DIV_U, GRAD_P, GRAD_GAMMA)
        return base + ((LAPLACIAN, RHO0) if self.nu > 0 else ())

    def outputs(self):
        return (DRHO_DT, DU_DT, EVALUATIONS)

    def run(self, access):
        real = access.real
        g = np.zeros(access.ndim, dtype=real)
        if self.gravity:
            g[:] = self.gravity
        grad_p = access["grad_p"]
        lap = access["lap_u"] if self.nu > 0 else grad_p
        wcsph_rates(access["rho"], access["p"], access["div_u"], grad_p, access["grad_gamma"],
                    lap, real.type(self.k), real.type(self.nu * (access["rho0"] if self.nu > 0 else 1.0)), g,
                    access["drho_dt"], access["du_dt"])
        access["rate_evaluations"] = access.get("rate_evaluations", 0) + 1
