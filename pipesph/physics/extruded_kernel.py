"""The 2-D kernel that a z-uniform 3-D lattice sums the Wendland quintic to.

On a lattice extruded along z (planes dz apart, every field the same on every plane, as in
``pipelines/tgv_extruded.toml``) a 3-D SPH sum over the neighbours of i is, plane by plane,

    sum_j A_j W3(|r_ij|) = sum over columns c of A_c [dz sum_k W3(sqrt(rho_ic^2 + (k dz)^2))]

with rho_ic the x-y distance: the 2-D sum of the kernel in brackets,

    W_ext(rho) = dz sum_k W3(sqrt(rho^2 + (k dz)^2))  [1/m^2],

and its gradient's x-y part is the same sum of the 3-D gradients (the z parts cancel). So
the extruded 3-D run *is* a 2-D run with W_ext, term by term (the Morris viscosity too, with
``eta2 = 0``): ``tests/test_extruded_projection.py`` checks that to round-off, and
``benchmarks/throughput_3d.py --extruded`` uses it to split the extruded run's difference
from the 2-D one into the kernel's shape and the rest.

Here dz / h = 1 / 1.9, the extruded pipeline's (h/dx = 1.9, dz = dx): in units of q = rho/h,
f_ext(q) = sum_{|k| <= 3} f3(sqrt(q^2 + (k a)^2)), a = 1/1.9, C_2 = C_3 a, and
g_ext(q) = f_ext'(q)/q = sum_k g3(sqrt(q^2 + (k a)^2)). Not a registered kernel: a test or a
benchmark registers this module as a plugin (``pipesph.testing.use_plugin``).
"""
from __future__ import annotations

import math

import numba

from ..engine.hookspecs import hookimpl
from .kernels import WENDLAND_QUINTIC, SmoothingKernel, wendland_quintic_f, wendland_quintic_g

#: the plane spacing over h of the extruded lattice this kernel is for
DZ_OVER_H = 1.0 / 1.9
#: planes on each side of a particle's own within the support 2h (3 a = 1.58 < 2 < 4 a)
PLANES = int(2.0 / DZ_OVER_H)


@numba.njit(cache=True)
def _over_planes(q, gradient):
    """sum over the planes |k| <= PLANES of the quintic's f (or g) at sqrt(q^2 + (k a)^2)."""
    total = wendland_quintic_g(q) if gradient else wendland_quintic_f(q)
    for k in range(1, PLANES + 1):
        z = k * DZ_OVER_H
        radius = math.sqrt(q * q + z * z)
        total += 2.0 * (wendland_quintic_g(radius) if gradient else wendland_quintic_f(radius))
    return total


@numba.njit(cache=True)
def wendland_quintic_extruded_f(q):
    """f_ext(q) = sum over the planes |k| <= 3 of the Wendland quintic's f(sqrt(q^2 + (k a)^2))."""
    return _over_planes(q, False)


@numba.njit(cache=True)
def wendland_quintic_extruded_g(q):
    """g_ext(q) = f_ext'(q) / q = sum over the planes of the quintic's g(sqrt(q^2 + (k a)^2))."""
    return _over_planes(q, True)


WENDLAND_QUINTIC_EXTRUDED = SmoothingKernel(
    name="wendland_quintic_extruded",
    support=2.0,
    f=wendland_quintic_extruded_f,
    g=wendland_quintic_extruded_g,
    norms={2: WENDLAND_QUINTIC.norm(3) * DZ_OVER_H},
)


@hookimpl
def pipesph_register_kernels():
    """This module as a plugin (``use_plugin(extruded_kernel, name="extruded_kernel")``)."""
    return [WENDLAND_QUINTIC_EXTRUDED]
