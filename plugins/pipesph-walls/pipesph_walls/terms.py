"""Pair terms of dummy-particle walls (Adami, Hu & Adams 2012), fused into neighbour groups.

Notation: particle kinds ``kind`` (0 fluid, 1 wall); ``(dx, dy, dz) = r_i - r_j``;
``grad_i W_ij = gw (dx, dy, dz)``; ``V_j = m_j / rho_j``. Every term here acts on one kind
of pair only and returns zeros for the others, so it may share a loop with any term.
"""
from __future__ import annotations

import numba

from pipesph import Field, PairTerm, Param, vector
from pipesph.physics.pair_terms import divergence_pair

FLUID, WALL = 0, 1

WALL_SHEPARD = Field("wall_S", units="1", doc="sum over fluid neighbours of W_wf (walls only)")
WALL_P = Field("wall_pW", units="Pa", doc="sum over fluid neighbours of p_f W_wf (walls only)")
WALL_RHO_R = vector("wall_rhoRW", units="kg m-2",
                    doc="sum over fluid neighbours of rho_f (r_w - r_f) W_wf (walls only)")
WALL_U = vector("wall_uW", units="m s-1", doc="sum over fluid neighbours of u_f W_wf (walls only)")
U_GHOST = vector("u_ghost", units="m s-1",
                 doc="velocity a fluid particle's viscous term sees: u (fluid), the ghost "
                     "velocity 2 u_w - u~_w (no-slip) or its reflection (free-slip) (walls)")
U_DIV = vector("u_div", units="m s-1",
               doc="velocity the continuity sum sees: u (fluid), the prescribed wall "
                   "velocity or only its normal part (walls; walls.state's 'continuity')")
WALL_POWER = Field("wall_power", units="W",
                   doc="-V_f sum_w V_w (p_w u_f + p_f u_div_w) . grad W_fw (fluid; docs/walls.md, "
                       "'Energy through the walls')")
WALL_POWER_EXT = Field("wall_power_ext", units="W",
                       doc="u_w . (pair forces of the walls on f): work of the prescribed wall "
                           "motion (fluid)")
WALL_POWER_EXT_MU = Field("wall_power_ext_mu", units="W",
                          doc="u_w . (viscous pair forces of the walls on f): the viscous part "
                              "of wall_power_ext (fluid)")
WALL_POWER_MU = Field("wall_power_mu", units="W",
                      doc="viscous power of the walls on f, part of P_mu (fluid)")
WALL_Q = Field("wall_q", units="W",
               doc="V_f sum_w V_w p_w u_f . grad W_fw, whose |.| sums to R_wall (fluid)")


@numba.njit(cache=True)
def extrapolation_pair(i, j, dx, dy, dz, r, h, w, gw, kind, p, rho, u):
    if kind[i] != WALL or kind[j] != FLUID:
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    uz = u[j, 2] if u.shape[1] == 3 else 0.0
    f = rho[j] * w
    return (w, p[j] * w, f * dx, f * dy, f * dz, u[j, 0] * w, u[j, 1] * w, uz * w)


class WallExtrapolation(PairTerm):
    """The fluid sums a wall particle's state is extrapolated from (Adami et al. 2012,
    Eqs. 22 and 27): S_w = sum_f W_wf, sum_f p_f W_wf, sum_f rho_f r_wf W_wf, sum_f u_f W_wf
    over FLUID neighbours f of every wall particle w (zeros on fluid particles)."""

    name = "walls.extrapolation"
    pair = extrapolation_pair
    #: non-zero on wall rows only: the group walks no fluid row's neighbours
    rows = ("kind[i] == 1", ("kind",))
    reads = ("kind", "p", "rho", "u")
    writes = (WALL_SHEPARD, WALL_P, WALL_RHO_R, WALL_U)


@numba.njit(cache=True)
def wall_divergence_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u_div):
    # the core pair; its own name here because a pair's arguments are named as the fields
    return divergence_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u_div)


class WallVelocityDivergence(PairTerm):
    """<div u>_i = sum_j V_j (u_j - u_i) . grad_i W_ij (Eq. 6) [s-1] with a wall neighbour's
    ``u_div`` (u on fluid particles): the core term where every wall velocity enters in
    full, or only its normal part (a wall moving along itself then compresses nothing, also
    where its velocity ends, as at the ends of a lid). Replaces ``term.velocity_divergence``
    where walls exist."""

    name = "walls.velocity_divergence"
    pair_symmetry = "swap"
    pair = wall_divergence_pair
    reads = ("m", "rho", U_DIV)
    writes = ("div_u",)


@numba.njit(cache=True)
def wall_viscosity_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u_ghost, eta2):
    # Morris: 2 V_j (u_i - u_j) (r_ij . gradW_ij) / (r^2 + eta2 h^2), with j's ghost velocity
    if i == j:
        return (0.0, 0.0, 0.0)
    f = 2.0 * m[j] / rho[j] * gw * r * r / (r * r + eta2 * h * h)
    uz = (u_ghost[i, 2] - u_ghost[j, 2]) if u_ghost.shape[1] == 3 else 0.0
    return (f * (u_ghost[i, 0] - u_ghost[j, 0]), f * (u_ghost[i, 1] - u_ghost[j, 1]), f * uz)


class WallViscosityMorris(PairTerm):
    """Morris Laplacian <lap u>_i = sum_j 2 V_j (u_i - u_j) (r_ij . grad W) / (r^2 + eta2 h^2)
    [m-1 s-1] with a wall neighbour's ghost velocity (``u_ghost``: u for fluid particles), so
    the no-slip (or free-slip) condition enters the viscous term (Adami et al. 2012, Eq. 23).
    Replaces ``term.viscosity_morris`` where walls exist."""

    name = "walls.viscosity_morris"
    #: j's share is the swapped call; on fluid-fluid pairs u_ghost = u: the core term's values
    pair_symmetry = "swap"
    pair = wall_viscosity_pair
    reads = ("m", "rho", U_GHOST)
    writes = ("lap_u",)
    eta2 = Param(float, 0.01, doc="regularisation eta^2 in units of h^2")

    def constants(self):
        return (self.eta2,)


@numba.njit(cache=True)
def wall_power_pair(i, j, dx, dy, dz, r, h, w, gw, kind, m, rho, p, u, u_ghost, u_div, mu,
                    eta2):
    if kind[i] != FLUID or kind[j] != WALL:
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    vv = m[i] / rho[i] * m[j] / rho[j]
    d = u.shape[1]
    # u . grad W for the fluid velocity, the wall's (in the continuity sum: u_div) and the
    # wall's prescribed one (its work), and the ghost difference
    uf = u[i, 0] * dx + u[i, 1] * dy
    uc = u_div[j, 0] * dx + u_div[j, 1] * dy
    uw = u[j, 0] * dx + u[j, 1] * dy
    if d == 3:
        uf += u[i, 2] * dz
        uc += u_div[j, 2] * dz
        uw += u[j, 2] * dz
    uf *= gw
    uc *= gw
    uw *= gw
    power = -vv * (p[j] * uf + p[i] * uc)
    q = vv * p[j] * uf
    # viscous pair force on f: 2 mu V_f V_w (u_f - ug_w) F, F = r^2 gw / (r^2 + eta2 h^2)
    F = 2.0 * mu * vv * gw * r * r / (r * r + eta2 * h * h)
    visc = 0.0
    ext_mu = 0.0
    for a in range(d):
        du = u[i, a] - u_ghost[j, a]
        visc += F * du * u[i, a]
        ext_mu += F * du * u[j, a]
    ext = ext_mu - vv * (p[i] + p[j]) * uw  # u_w . (F^mu + F^p)
    return (power, ext, visc, q, ext_mu)


class WallPower(PairTerm):
    """Per fluid particle, the powers exchanged with the walls (fluid-wall pairs only):
    ``wall_power`` = -V_f sum_w V_w (p_w u_f + p_f u_div_w) . grad W_fw (what the balance
    of a run with walls leaves over: docs/walls.md), ``wall_power_ext`` = u_w . (pair
    forces), ``wall_power_mu`` (the walls' share of P_mu), ``wall_q`` (R_wall's summand),
    ``wall_power_ext_mu`` (the viscous part of ``wall_power_ext``)."""

    name = "walls.power"
    #: j's share is the swapped call (zeros unless j is the fluid particle): declaring it
    #: lets the rates' group visit each pair once (without it the whole group fell back to
    #: ordered pairs, twice the pair visits)
    pair_symmetry = "swap"
    pair = wall_power_pair
    reads = ("kind", "m", "rho", "p", "u", U_GHOST, U_DIV)
    writes = (WALL_POWER, WALL_POWER_EXT, WALL_POWER_MU, WALL_Q, WALL_POWER_EXT_MU)
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity (as in sph.rates)")
    rho0 = Param(float, 1.0, units="kg m-3", doc="reference density (mu = nu rho0)")
    eta2 = Param(float, 0.01, doc="regularisation eta^2 in units of h^2 (as the viscosity)")

    def constants(self):
        return (self.nu * self.rho0, self.eta2)
