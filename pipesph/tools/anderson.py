"""Anderson acceleration (type II) of the implicit midpoint's inner fixed point.

Unknowns x = (lambda, mu), map G(x) = SPH rates at the stage built from x, residual
f = G(x) - x. Least squares in the energy-weighted norm: sqrt(m) on velocity rates,
sqrt(m) c0/rho0 on density rates, so both parts weigh as powers. With memory k:

    gamma = argmin || f_k - dF gamma ||,   x_{k+1} = x_k + f_k - (dX + dF) gamma

where the columns of dX, dF are the last k differences of x and f. The history lives in
state fields (N, width), because the neighbour search reorders every particle field.
"""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def weighted_residual(m, du_dt, drho_dt, lam, mu, density_weight, x, f):
    """x = W (lambda, mu), f = W (G - x) with W = sqrt(m) (1, ..., 1, c0/rho0). (N, d+1)."""
    n, d = lam.shape
    for i in range(n):
        w = np.sqrt(m[i])
        for k in range(d):
            x[i, k] = w * lam[i, k]
            f[i, k] = w * (du_dt[i, k] - lam[i, k])
        wr = w * density_weight
        x[i, d] = wr * mu[i]
        f[i, d] = wr * (drho_dt[i] - mu[i])


@numba.njit(cache=True)
def push_history(x, f, x_prev, f_prev, dx_hist, df_hist, slot):
    """Store x - x_prev, f - f_prev in column block ``slot``; then x_prev, f_prev = x, f."""
    n, w = x.shape
    base = slot * w
    for i in range(n):
        for k in range(w):
            dx_hist[i, base + k] = x[i, k] - x_prev[i, k]
            df_hist[i, base + k] = f[i, k] - f_prev[i, k]
            x_prev[i, k] = x[i, k]
            f_prev[i, k] = f[i, k]


@numba.njit(cache=True)
def normal_equations(f, df_hist, columns):
    """G = dF^T dF (columns x columns) and b = dF^T f."""
    n, w = f.shape
    g = np.zeros((columns, columns))
    b = np.zeros(columns)
    for i in range(n):
        for a in range(columns):
            fa = 0.0
            for k in range(w):
                fa += df_hist[i, a * w + k] * f[i, k]
            b[a] += fa
            for c in range(a, columns):
                s = 0.0
                for k in range(w):
                    s += df_hist[i, a * w + k] * df_hist[i, c * w + k]
                g[a, c] += s
    for a in range(columns):
        for c in range(a):
            g[a, c] = g[c, a]
    return g, b


@numba.njit(cache=True)
def anderson_update(x, f, dx_hist, df_hist, gamma, m, density_weight, lam, mu):
    """lambda, mu = W^-1 (x + f - (dX + dF) gamma)."""
    n, d = lam.shape
    w = d + 1
    columns = gamma.size
    for i in range(n):
        inv = 1.0 / np.sqrt(m[i])
        for k in range(w):
            v = x[i, k] + f[i, k]
            for a in range(columns):
                v -= (dx_hist[i, a * w + k] + df_hist[i, a * w + k]) * gamma[a]
            if k < d:
                lam[i, k] = v * inv
            else:
                mu[i] = v * inv / density_weight


def solve_gamma(g: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least-squares coefficients, regularised relative to the Gram matrix' scale."""
    scale = np.trace(g) / max(len(b), 1)
    if not np.isfinite(scale) or scale <= 0:
        return np.zeros_like(b)
    reg = g + 1e-12 * scale * np.eye(len(b))
    try:
        return np.linalg.solve(reg, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(reg, b, rcond=None)[0]
