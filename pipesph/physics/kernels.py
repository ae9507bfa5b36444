"""SPH smoothing kernels.

A kernel is ``W(r, h) = C_d / h**d * f(q)`` with ``q = r / h`` and compact
support ``support * h``.  For each built-in kernel this module provides two
scalar numba functions that other jitted code may import directly:

``<name>_f(q)``
    the shape ``f(q)`` (dimensionless, 0 for ``q >= support``);
``<name>_g(q)``
    ``f'(q) / q`` written without a division by ``q`` (finite at ``q = 0``,
    0 for ``q >= support``), so that
    ``grad_i W_ij = r_ij * C_d / h**(d + 2) * g(q_ij)``  [1/m^(d+1)].

Both are compiled for float32 and float64 scalars and return the input's
precision inside jitted code (arithmetic is carried out in float64).

``SmoothingKernel`` bundles a kernel's functions with its normalisation
constants; ``BUILTIN_KERNELS`` maps names to instances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

__all__ = [
    "BUILTIN_KERNELS",
    "SmoothingKernel",
    "cubic_spline_f",
    "cubic_spline_g",
    "wendland_quintic_f",
    "wendland_quintic_g",
]

_SCALAR_SIGS = ["float32(float32)", "float64(float64)"]


# --------------------------------------------------------------------------
# Quintic Wendland (C2), support 2h:  f = (1 + 2q)(2 - q)^4
# --------------------------------------------------------------------------
@numba.njit(cache=True)
def wendland_quintic_f(q):
    """Quintic Wendland shape ``(1 + 2q)(2 - q)^4`` for ``0 <= q < 2``, else 0."""
    if q < 2.0:
        t = 2.0 - q
        t2 = t * t
        return (1.0 + 2.0 * q) * t2 * t2
    return 0.0


@numba.njit(cache=True)
def wendland_quintic_g(q):
    """``f'(q)/q = -10 (2 - q)^3`` for ``0 <= q < 2``, else 0."""
    if q < 2.0:
        t = 2.0 - q
        return -10.0 * t * t * t
    return 0.0


# --------------------------------------------------------------------------
# Cubic (M4) B-spline, support 2h
# --------------------------------------------------------------------------
@numba.njit(cache=True)
def cubic_spline_f(q):
    """M4 B-spline: ``1 - 1.5q^2 + 0.75q^3`` (q < 1), ``0.25(2 - q)^3`` (1 <= q < 2), else 0."""
    if q < 1.0:
        return 1.0 - q * q * (1.5 - 0.75 * q)
    if q < 2.0:
        t = 2.0 - q
        return 0.25 * t * t * t
    return 0.0


@numba.njit(cache=True)
def cubic_spline_g(q):
    """``f'(q)/q``: ``-3 + 2.25q`` (q < 1), ``-0.75(2 - q)^2 / q`` (1 <= q < 2), else 0."""
    if q < 1.0:
        return -3.0 + 2.25 * q
    if q < 2.0:
        t = 2.0 - q
        return -0.75 * t * t / q
    return 0.0


class _Elementwise:
    """The element-wise (ufunc) version of a scalar kernel function, for the numpy helpers;
    dtype-preserving. Built on first use: an eager ``numba.vectorize`` builds its ufunc
    wrapper at import even from a warm cache (about 0.4 s per function and signature),
    which every run would pay while only tests and analysis scripts call it."""

    def __init__(self, scalar):
        self.scalar = scalar
        self._ufunc = None

    def __call__(self, q):
        if self._ufunc is None:
            scalar = self.scalar

            @numba.vectorize(_SCALAR_SIGS, cache=True)
            def elementwise(q):
                return scalar(q)
            self._ufunc = elementwise
        return self._ufunc(q)


def _elementwise(scalar) -> _Elementwise:
    return _Elementwise(scalar)


@dataclass(frozen=True)
class SmoothingKernel:
    """A compactly supported SPH kernel ``W = C_d / h^d f(r/h)``.

    name:    registry name.
    support: support radius in units of h (W = 0 for r >= support * h).
    f, g:    scalar numba functions of q (see module docstring).
    norms:   {ndim: C_d}, dimensionless normalisation constants.
    f_vec, g_vec: optional element-wise (ufunc) versions of f and g used by
             the numpy helpers; ``np.vectorize`` of f/g when omitted.
    """

    name: str
    support: float
    f: Any
    g: Any
    norms: dict[int, float] = field(hash=False)
    f_vec: Any = field(default=None, repr=False, compare=False)
    g_vec: Any = field(default=None, repr=False, compare=False)

    def norm(self, ndim: int) -> float:
        """Normalisation constant ``C_d`` for ``ndim`` dimensions (ValueError if unsupported)."""
        try:
            return float(self.norms[int(ndim)])
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                f"kernel {self.name!r} has no normalisation for ndim={ndim!r}; "
                f"supported: {sorted(self.norms)}"
            ) from None

    def support_radius(self, h: float) -> float:
        """Support radius ``support * h`` [m]."""
        return self.support * h

    def _q(self, r, h):
        r = np.asarray(r)
        dtype = r.dtype if r.dtype in (np.float32, np.float64) else np.float64
        return (np.asarray(r, dtype=dtype) / np.asarray(h, dtype=dtype)).astype(dtype, copy=False)

    def _apply(self, which: str, q):
        fn = self.f_vec if which == "f" else self.g_vec
        if fn is None:
            scalar = self.f if which == "f" else self.g
            fn = np.vectorize(lambda x: scalar(float(x)), otypes=[np.float64])
        # The compiled loop may evaluate both branches of a piecewise kernel in
        # SIMD lanes (e.g. (2-q)^2/q at q = 0); the selected results are exact,
        # only the floating-point status flag would be reported.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return fn(q)

    def value(self, r, h, ndim: int):
        """W(r, h) [1/m^d] for distances r [m] (any shape) and smoothing length h [m]."""
        c = self.norm(ndim)
        q = self._q(r, h)
        return c / np.asarray(h, dtype=q.dtype) ** ndim * self._apply("f", q)

    def gradient_factor(self, r, h, ndim: int):
        """F(r, h) [1/m^(d+2)] with ``grad_i W_ij = r_ij * F(|r_ij|, h)``; same shape as r."""
        c = self.norm(ndim)
        q = self._q(r, h)
        return c / np.asarray(h, dtype=q.dtype) ** (ndim + 2) * self._apply("g", q)


WENDLAND_QUINTIC = SmoothingKernel(
    name="wendland_quintic",
    support=2.0,
    f=wendland_quintic_f,
    g=wendland_quintic_g,
    norms={2: 7.0 / (64.0 * math.pi), 3: 21.0 / (256.0 * math.pi)},
    f_vec=_elementwise(wendland_quintic_f),
    g_vec=_elementwise(wendland_quintic_g),
)

CUBIC_SPLINE = SmoothingKernel(
    name="cubic_spline",
    support=2.0,
    f=cubic_spline_f,
    g=cubic_spline_g,
    norms={2: 10.0 / (7.0 * math.pi), 3: 1.0 / math.pi},
    f_vec=_elementwise(cubic_spline_f),
    g_vec=_elementwise(cubic_spline_g),
)

BUILTIN_KERNELS: dict[str, SmoothingKernel] = {
    WENDLAND_QUINTIC.name: WENDLAND_QUINTIC,
    CUBIC_SPLINE.name: CUBIC_SPLINE,
}
