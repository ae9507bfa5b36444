"""Discrete-gradient pressure of the linear EOS for the energy-exact implicit midpoint.

    p_hat = rho~^2 (e(rho^{n+1}) - e(rho^n)) / (rho^{n+1} - rho^n),   rho~ = (rho^n + rho^{n+1})/2

With this pressure in the momentum equation and V = m/rho~ in continuity and momentum at the
midpoint configuration, E_k + E_c changes by exactly zero per converged step (k = 2, mu = 0):
E_c^{n+1} - E_c^n = dt sum m p_hat/rho~^2 mu is then the exact change, and skew-adjointness
closes the balance. The current density is rho~ (the midpoint stage, or the analysis'
extended midpoint) and ``rho_n`` the step's start, so rho^{n+1} = 2 rho~ - rho^n.

Evaluated without cancellation: with a = rho^n, b = rho^{n+1}, z = (b - a)/a,
eps = (a - rho0)/rho0 and M(z) = (1 + z) ln(1 + z)/z,

    p_hat = rho~^2 [ c0^2/a (eps M + (M - 1)) / ((1 + eps)(1 + z)) + p0/(a b) ]

where M - 1 = sum_k (-1)^(k+1) z^k / (k (k+1)) for |z| < 0.1. p_hat -> p(rho) as z -> 0.
"""
from __future__ import annotations

import math

import numba

from .eos import PressureEOS


@numba.njit(cache=True)
def m_minus_one(z):
    """M(z) - 1 with M(z) = (1 + z) ln(1 + z) / z, accurate for every z > -1."""
    if abs(z) < 0.1:
        total = 0.0
        power = z
        for k in range(1, 22):
            term = power / (k * (k + 1))
            total += term if k % 2 == 1 else -term
            power *= z
        return total
    return ((1.0 + z) * math.log1p(z) - z) / z


@numba.njit(cache=True)
def discrete_gradient_pressure(dev_mid, dev_start, p, rho0, c0, p0):
    """p_hat (N,) from the density deviations rho - rho0 at the midpoint (dev_mid) and at the
    step start (dev_start), both (N,)."""
    c2 = c0 * c0
    for i in range(dev_mid.size):
        a = rho0 + dev_start[i]
        rbar = rho0 + dev_mid[i]
        b = 2.0 * rbar - a
        z = 2.0 * (dev_mid[i] - dev_start[i]) / a
        eps = dev_start[i] / rho0
        mm1 = m_minus_one(z)
        q = c2 / a * (eps * (1.0 + mm1) + mm1) / ((1.0 + eps) * (1.0 + z)) + p0 / (a * b)
        p[i] = rbar * rbar * q


class LinearDiscreteGradientEOS(PressureEOS):
    """Discrete-gradient pressure p_hat of the linear EOS (energy-exact midpoint).

    Use it inside the implicit midpoint's rate evaluations (and the analysis' evaluation of
    such a run) instead of eos.linear; rho must be the midpoint density (rho^n + rho^{n+1})/2.
    """

    name = "eos.linear_discrete_gradient"
    reads = ("rho_dev", "rho_dev_n", "rho0")

    def run(self, a):
        discrete_gradient_pressure(a["rho_dev"], a["rho_dev_n"], a["p"], a["rho0"], self.c0,
                                   self.p0)
