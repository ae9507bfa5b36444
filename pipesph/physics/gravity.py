"""Gravity: the body force g(t) = phi(t) g with an optional start-up ramp.

The ramp (Adami, Hu & Adams 2012, Eq. 13) switches gravity on smoothly over ``t_ramp``:

    phi(t) = (sin((t / t_ramp - 1/2) pi) + 1) / 2   for t < t_ramp,   1 afterwards,

so a fluid started from rest at uniform density is not hit by the full weight at once. The
potential energy is E_g = -sum_f m_f g(t) . r_f (reference level r = 0, the tank floor of
the wall cases); with a ramp it has an explicit time derivative, booked with the position
update's share of the gravity power in ``P_g_pos`` (:mod:`pipesph.tools.analysis`).
"""
from __future__ import annotations

import math

import numpy as np


def ramp_factor(t: float, t_ramp: float) -> float:
    """phi(t) in [0, 1]: the ramp of the module docstring; 1 when ``t_ramp`` <= 0."""
    if t_ramp <= 0.0 or t >= t_ramp:
        return 1.0
    if t <= 0.0:
        return 0.0
    return 0.5 * (math.sin((t / t_ramp - 0.5) * math.pi) + 1.0)


def gravity_at(gravity, t: float, t_ramp: float, ndim: int, real=np.float64) -> np.ndarray:
    """g(t) as an (ndim,) array of dtype ``real`` [m s-2]; zeros when ``gravity`` is empty."""
    g = np.zeros(ndim, dtype=real)
    if gravity:
        g[:] = np.asarray(gravity, dtype=np.float64) * ramp_factor(t, t_ramp)
    return g
