"""Pair terms of the WC-SPH operators (spec Sec. 1), fused by ``sph.interactions``.

Sign conventions: ``(dx, dy, dz) = r_i - r_j``; ``grad_i W_ij = gw (dx, dy, dz)``;
``V_j = m_j / rho_j``. Bulk sums only: a free surface is plain kernel truncation.

Pair symmetry (``pair_symmetry``, read by ``sph.interactions``, see
:data:`pipesph.neighbours.fused_loop.SYMMETRIES`). Every term here declares ``"swap"``: the
contribution of the pair {i, j} to particle j is the same function called from j's side,
``pair(j, i, -dx, -dy, -dz, r, h, w, gw, ...)`` (r, w and gw are symmetric), so the group may
evaluate each unordered pair once and call the pair function twice. None of them is exactly
symmetric or antisymmetric: each carries the neighbour's volume V_j = m_j / rho_j, and the
swapped call carries V_i, so "j's share = +-i's share" holds only where V_i = V_j (a uniform
lattice at rest), not in general; declaring it would change the results.
"""
from __future__ import annotations

from math import inf

import numba

from ..engine.tool import PairTerm
from ..engine.tool_parameters import Param, non_negative
from ..engine.variables import Field


@numba.njit(cache=True)
def velocity_difference_dot(u, a, b, dx, dy, dz):
    """(u_a - u_b) . (dx, dy, dz) [m2 s-1]; dz is used only in 3-D."""
    s = (u[a, 0] - u[b, 0]) * dx + (u[a, 1] - u[b, 1]) * dy
    if u.shape[1] == 3:
        s += (u[a, 2] - u[b, 2]) * dz
    return s


@numba.njit(cache=True)
def shepard_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho):
    return (m[j] / rho[j] * w,)


@numba.njit(cache=True)
def summation_density_pair(i, j, dx, dy, dz, r, h, w, gw, m):
    return (m[j] * w,)


@numba.njit(cache=True)
def shepard_gradient_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho):
    f = m[j] / rho[j] * gw
    return (f * dx, f * dy, f * dz)


@numba.njit(cache=True)
def divergence_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u):
    f = m[j] / rho[j] * gw
    return (f * velocity_difference_dot(u, j, i, dx, dy, dz),)


@numba.njit(cache=True)
def pressure_gradient_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, p):
    f = m[j] / rho[j] * (p[j] - p[i]) * gw
    return (f * dx, f * dy, f * dz)


@numba.njit(cache=True)
def morris_laplacian_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u, eta2):
    # 2 V_j (u_i - u_j) (r_ij . gradW_ij) / (r^2 + eta2 h^2);  r_ij . gradW_ij = gw r^2
    if i == j:  # the self pair adds nothing (and would be 0/0 with eta2 = 0)
        return (0.0, 0.0, 0.0)
    f = 2.0 * m[j] / rho[j] * gw * r * r / (r * r + eta2 * h * h)
    uz = (u[i, 2] - u[j, 2]) if u.shape[1] == 3 else 0.0
    return (f * (u[i, 0] - u[j, 0]), f * (u[i, 1] - u[j, 1]), f * uz)


@numba.njit(cache=True)
def monaghan_cleary_laplacian_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, u, factor, eta2):
    # factor = 2 (d + 2); sum V_j (u_ij . r_ij) / (r^2 + eta2 h^2) gradW_ij
    if i == j:
        return (0.0, 0.0, 0.0)
    s = velocity_difference_dot(u, i, j, dx, dy, dz)
    f = factor * m[j] / rho[j] * s / (r * r + eta2 * h * h) * gw
    return (f * dx, f * dy, f * dz)


@numba.njit(cache=True)
def nearest_neighbour_pair(i, j, dx, dy, dz, r, h, w, gw):
    return (inf if i == j else r,)


class NearestNeighbour(PairTerm):
    """r_min_i = min over j != i inside the support of |r_ij| [m] (inf: no neighbour).

    Combined by "min", not summed: one comparison per pair, in the same neighbour loop as the
    operators. Read by ``diagnostic.min_pair_distance``.
    """

    name = "term.nearest_neighbour"
    combine = "min"
    #: |r_ij| is the same from both sides
    pair_symmetry = "symmetric"
    pair = nearest_neighbour_pair
    writes = ("r_min",)


class VolumeWeightedTerm(PairTerm):
    """A sum over j weighted by the neighbour's volume V_j = m_j / rho_j: j's share of a pair
    is the term called from j's side, which carries V_i ("swap"; see the module docstring).
    """

    pair_symmetry = "swap"
    reads = ("m", "rho")


class Shepard(VolumeWeightedTerm):
    """Shepard factor gamma_i = sum_j V_j W_ij (self term included). Dimensionless."""

    name = "term.shepard"
    # j's share V_i W_ij is i's share V_j W_ij with V_j -> V_i: a swapped call, not a sign
    pair = shepard_pair
    writes = ("gamma",)


#: the summation density, written by term.summation_density, read by density.reinitialise
RHO_SUM = Field("rho_sum", units="kg m-3", doc="summation density sum_j m_j W_ij")


class SummationDensity(PairTerm):
    """rho_sum_i = sum_j m_j W_ij [kg m-3] (self term included): the density the particle
    positions imply (truncated near a free surface). Read by ``density.reinitialise``."""

    name = "term.summation_density"
    #: j's share m_i W_ij is the swapped call
    pair_symmetry = "swap"
    pair = summation_density_pair
    reads = ("m",)
    writes = (RHO_SUM,)


class ShepardGradient(VolumeWeightedTerm):
    """<grad gamma>_i = sum_j V_j grad_i W_ij (Eq. 5) [m-1]. Zero in the bulk of a lattice."""

    name = "term.shepard_gradient"
    # j's share V_i grad_j W_ji = -V_i gw r_ij: antisymmetric only if V_i = V_j
    pair = shepard_gradient_pair
    writes = ("grad_gamma",)


class VelocityDivergence(VolumeWeightedTerm):
    """Antisymmetric divergence <div u>_i = sum_j V_j (u_j - u_i) . grad_i W_ij (Eq. 6) [s-1]."""

    name = "term.velocity_divergence"
    # j's share V_i (u_i - u_j) . grad_j W_ji = V_i (u_j - u_i) . gw r_ij: symmetric only if
    # V_i = V_j
    pair = divergence_pair
    reads = ("m", "rho", "u")
    writes = ("div_u",)


class PressureGradient(VolumeWeightedTerm):
    """Antisymmetric gradient <grad p>_i = sum_j V_j (p_j - p_i) grad_i W_ij (Eq. 7) [Pa m-1]."""

    name = "term.pressure_gradient"
    # j's share V_i (p_i - p_j) grad_j W_ji = V_i (p_j - p_i) gw r_ij: symmetric only if
    # V_i = V_j
    pair = pressure_gradient_pair
    reads = ("m", "rho", "p")
    writes = ("grad_p",)


class ViscousTerm(VolumeWeightedTerm):
    """A viscous term <lap u>_i [m-1 s-1], regularised by eta2 h^2 in its denominator."""

    reads = ("m", "rho", "u")
    writes = ("lap_u",)
    eta2 = Param(float, 0.01, doc="regularisation eta^2 (in units of h^2)", check=non_negative)


class MorrisLaplacian(ViscousTerm):
    """Morris viscous term <lap u>_i = sum_j 2 V_j (u_i - u_j)(r_ij . gradW_ij)/(r^2 + eta2 h^2)."""

    name = "term.viscosity_morris"
    # j's share 2 V_i (u_j - u_i) F_ij (F symmetric): antisymmetric only if V_i = V_j
    pair = morris_laplacian_pair

    def constants(self):
        return (self.eta2,)


class MonaghanClearyLaplacian(ViscousTerm):
    """Monaghan-Cleary viscous term 2(d+2) sum_j V_j (u_ij . r_ij)/(r^2 + eta2 h^2) gradW_ij."""

    name = "term.viscosity_monaghan_cleary"
    # j's share V_i (u_ji . r_ji) gw r_ji / (...) = -(V_i / V_j) times i's share:
    # antisymmetric only if V_i = V_j
    pair = monaghan_cleary_laplacian_pair

    def constants(self):
        return (2.0 * (self.context.ndim + 2), self.eta2)
