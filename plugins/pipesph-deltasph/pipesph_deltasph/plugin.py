"""Tools of the delta-SPH plugin, registered through ``pipesph_register_tools``."""
from __future__ import annotations

import numba
import numpy as np

import pipesph
from pipesph import Field, PairTerm, Param, Scalar, Tool

DIFFUSION = Field("delta_rho", units="kg m-3 s-1", doc="delta-SPH density diffusion D_i")


@numba.njit(cache=True)
def diffusion_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, coefficient, eta2):
    # coefficient = delta c0; the group passes the smoothing length h
    # r_ji . grad_i W_ij = -gw r^2  (gw < 0 inside the support)
    return (coefficient * h * 2.0 * (rho[j] - rho[i]) * (-gw * r * r) / (r * r + eta2 * h * h)
            * m[j] / rho[j],)


class DeltaSPHDiffusion(PairTerm):
    """delta-SPH density diffusion D_i = delta h c0 sum_j 2 (rho_j - rho_i) (r_ji . grad W) V_j / (r^2 + eta^2 h^2)."""

    name = "deltasph.diffusion"
    pair = diffusion_pair
    reads = ("m", "rho")
    writes = (DIFFUSION,)
    adds_to = {"drho_dt": "delta_rho"}  # drho/dt += D, right after sph.rates writes drho/dt
    delta = Param(float, 0.1, doc="diffusion coefficient delta (0.1 is usual)")
    c0 = Param(float, units="m s-1", doc="speed of sound")
    eta2 = Param(float, 0.01, doc="regularisation eta^2 in units of h^2")

    def constants(self):
        return (self.delta * self.c0, self.eta2)


class DeltaSPHPower(Tool):
    """Power of the diffusive term <P_delta> = sum m p / rho^2 D [W] (an energy-balance term).

    Place it in the energy analysis, after ``analysis.balance``: there p, rho and D all
    belong to the analysed state t* (the modifier does).
    """

    name = "deltasph.power"
    reduction = True  # p, rho and D of one state (t*, in the analysis)
    reduces_across_ranks = True
    reads = ("m", "rho", "p", DIFFUSION)
    writes = (Scalar("P_delta", units="W", doc="delta-SPH diffusion power"),)

    def run(self, a):
        rho = np.asarray(a["rho"], dtype=np.float64)
        a["P_delta"] = a.comm.sum(float(np.sum(a["m"] * a["p"] / rho**2 * a["delta_rho"])))


@pipesph.hookimpl
def pipesph_register_tools():
    return [DeltaSPHDiffusion, DeltaSPHPower]



