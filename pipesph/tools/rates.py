"""Pointwise WC-SPH rates from the group sums (spec Eqs. 1-2)."""
from __future__ import annotations

import numba
import numpy as np

from ..engine.standard import resolve
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative


def gravity_param() -> Param:
    """The ``gravity`` parameter of the tools that take one [m s-2]."""
    return Param(list, [], item_type=float, units="m s-2", doc="gravity vector (empty: none)")


def gravity_vector(gravity: list, ndim: int, real) -> np.ndarray:
    """``gravity`` as an (ndim,) array of dtype ``real`` [m s-2] (zeros when empty)."""
    g = np.zeros(ndim, dtype=real)
    if gravity:
        g[:] = gravity
    return g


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
    k = Param(float, 2.0, doc="weight of the p grad(gamma) term")
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity (mu = nu rho0)",
               check=non_negative)
    gravity = gravity_param()

    def validate(self):
        if self.gravity and len(self.gravity) != self.context.ndim:
            raise ValueError(f"key 'gravity': expected {self.context.ndim} components, got "
                             f"{len(self.gravity)}")

    def inputs(self):
        viscous = ("lap_u", "rho0") if self.nu > 0 else ()
        return resolve(("rho", "p", "div_u", "grad_p", "grad_gamma") + viscous)

    def run(self, access):
        real = access.real
        g = gravity_vector(self.gravity, access.ndim, real)
        grad_p = access["grad_p"]
        lap = access["lap_u"] if self.nu > 0 else grad_p
        wcsph_rates(access["rho"], access["p"], access["div_u"], grad_p, access["grad_gamma"],
                    lap, real.type(self.k),
                    real.type(self.nu * (access["rho0"] if self.nu > 0 else 1.0)), g,
                    access["drho_dt"], access["du_dt"])
        access["rate_evaluations"] = access.get("rate_evaluations", 0) + 1
