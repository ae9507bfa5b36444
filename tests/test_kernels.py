"""Tests for pipesph.physics.kernels."""

import itertools
import math

import numba
import numpy as np
import pytest

from pipesph.physics.kernels import (
    BUILTIN_KERNELS,
    SmoothingKernel,
    cubic_spline_f,
    cubic_spline_g,
    wendland_quintic_f,
    wendland_quintic_g,
)

KERNELS = sorted(BUILTIN_KERNELS)


def _radial_integral(kernel: SmoothingKernel, ndim: int, h: float) -> float:
    """Integral of W over R^ndim by Gauss-Legendre on the polynomial pieces of f (exact)."""
    x, w = np.polynomial.legendre.leggauss(24)
    edges = np.linspace(0.0, kernel.support * h, 9)  # q = 0, 0.25, ..., 2: piece edges included
    total = 0.0
    for a, b in itertools.pairwise(edges):
        r = 0.5 * (b - a) * x + 0.5 * (a + b)
        wr = kernel.value(r, h, ndim)
        shell = 2.0 * math.pi * r if ndim == 2 else 4.0 * math.pi * r**2
        total += 0.5 * (b - a) * np.sum(w * wr * shell)
    return total


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("h", [1.0, 0.0137])
def test_normalisation(name, ndim, h):
    assert abs(_radial_integral(BUILTIN_KERNELS[name], ndim, h) - 1.0) < 1e-12


@pytest.mark.parametrize("name", KERNELS)
def test_g_matches_finite_difference(name):
    k = BUILTIN_KERNELS[name]
    eps = 1e-6
    for q in np.linspace(0.01, 1.99, 199):
        fd = (k.f(q + eps) - k.f(q - eps)) / (2.0 * eps)
        assert k.g(q) * q == pytest.approx(fd, rel=1e-6, abs=1e-8), q


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("ndim", [2, 3])
def test_gradient_factor_matches_dW_dr(name, ndim):
    k = BUILTIN_KERNELS[name]
    h = 0.05
    r = np.linspace(0.001, 0.099, 50)
    eps = 1e-8
    dwdr = (k.value(r + eps, h, ndim) - k.value(r - eps, h, ndim)) / (2.0 * eps)
    np.testing.assert_allclose(k.gradient_factor(r, h, ndim) * r, dwdr, rtol=1e-5, atol=1e-3)
    assert np.all(k.gradient_factor(r, h, ndim) <= 0.0)


@pytest.mark.parametrize("name", KERNELS)
def test_origin_finite_and_support_zero(name):
    k = BUILTIN_KERNELS[name]
    for fn in (k.f, k.g):
        assert math.isfinite(fn(0.0)) and math.isfinite(fn(np.float32(0.0)))
        for q in (2.0, 2.0 + 1e-12, 2.5, 1e6, math.inf):
            assert fn(q) == 0.0
    assert k.f(0.0) > k.f(0.5) > k.f(1.5) > k.f(1.999) > 0.0
    assert k.value(np.array([0.0]), 0.1, 2)[0] > 0.0
    assert np.all(k.value(np.array([0.2, 0.3]), 0.1, 3) == 0.0)
    assert np.all(k.gradient_factor(np.array([0.2, 0.3]), 0.1, 3) == 0.0)


def test_known_values():
    assert wendland_quintic_f(0.0) == 16.0
    assert wendland_quintic_f(1.0) == 3.0
    assert wendland_quintic_g(0.0) == -80.0
    assert cubic_spline_f(0.0) == 1.0
    assert cubic_spline_g(0.0) == -3.0


def test_cubic_spline_continuity_at_one():
    e = 1e-12
    assert cubic_spline_f(1.0 - e) == pytest.approx(cubic_spline_f(1.0), abs=1e-10)
    assert cubic_spline_f(1.0) == pytest.approx(0.25)
    assert cubic_spline_g(1.0 - e) == pytest.approx(cubic_spline_g(1.0), abs=1e-10)
    assert cubic_spline_g(1.0) == pytest.approx(-0.75)


def test_norm_errors_and_constants():
    wq = BUILTIN_KERNELS["wendland_quintic"]
    cs = BUILTIN_KERNELS["cubic_spline"]
    assert wq.norm(2) == pytest.approx(7.0 / (64.0 * math.pi))
    assert wq.norm(3) == pytest.approx(21.0 / (256.0 * math.pi))
    assert cs.norm(2) == pytest.approx(10.0 / (7.0 * math.pi))
    assert cs.norm(3) == pytest.approx(1.0 / math.pi)
    for bad in (1, 4, 0):
        with pytest.raises(ValueError):
            wq.norm(bad)
    assert wq.support == cs.support == 2.0
    hash(wq)  # frozen dataclass stays hashable despite the dict field


@numba.njit(cache=True)
def _eval_all(q):
    out = np.empty((4, q.size), dtype=q.dtype)
    for k in range(q.size):
        out[0, k] = wendland_quintic_f(q[k])
        out[1, k] = wendland_quintic_g(q[k])
        out[2, k] = cubic_spline_f(q[k])
        out[3, k] = cubic_spline_g(q[k])
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_jitted_use_and_dtypes(dtype):
    q = np.linspace(0.0, 2.5, 11).astype(dtype)
    out = _eval_all(q)
    assert out.dtype == dtype
    ref = _eval_all(q.astype(np.float64))
    np.testing.assert_allclose(out, ref, rtol=1e-5 if dtype == np.float32 else 0, atol=1e-5)
    for k in BUILTIN_KERNELS.values():
        assert k.value(q, dtype(0.1), 2).dtype == dtype
        assert k.gradient_factor(q, dtype(0.1), 3).dtype == dtype


def test_vectorised_fallback_without_ufunc():
    wq = BUILTIN_KERNELS["wendland_quintic"]
    plain = SmoothingKernel("wq_plain", 2.0, wq.f, wq.g, dict(wq.norms))
    r = np.linspace(0.0, 0.25, 7)
    np.testing.assert_allclose(plain.value(r, 0.1, 2), wq.value(r, 0.1, 2), rtol=1e-15)
    np.testing.assert_allclose(
        plain.gradient_factor(r, 0.1, 3), wq.gradient_factor(r, 0.1, 3), rtol=1e-15
    )
