"""Taylor-Green vortex in a periodic square (spec Sec. 6; paper Sec. 5.2)."""
from __future__ import annotations

import numpy as np

from ..engine.state import Box
from ..engine.tool_parameters import Param, at_least, positive
from .base import Case, ParticleSet, lattice


def taylor_green_velocity(r: np.ndarray, L: float, U0: float, amplitude: float = 1.0):
    """Analytic velocity (N, 2) at positions r (N, 2), scaled by ``amplitude``."""
    k = 2 * np.pi / L
    x, y = r[:, 0], r[:, 1]
    return amplitude * U0 * np.stack([np.sin(k * x) * np.cos(k * y),
                                      -np.cos(k * x) * np.sin(k * y)], axis=1)


def taylor_green_decay(t, L: float, nu: float):
    """Velocity amplitude factor exp(-2 nu (2 pi / L)^2 t)."""
    return np.exp(-2.0 * nu * (2 * np.pi / L) ** 2 * np.asarray(t))


class TaylorGreen(Case):
    """Four Taylor-Green vortices in a periodic L x L square; nx particles per side."""

    name = "case.taylor_green"
    nx = Param(int, 50, doc="particles per side", check=at_least(8))
    L = Param(float, 2 * np.pi, units="m", doc="side of the periodic square", check=positive)
    U0 = Param(float, 1.0, units="m s-1", doc="velocity amplitude", check=positive)
    rho0 = Param(float, 1.0, units="kg m-3", doc="reference density", check=positive)
    c0 = Param(float, 50.0, units="m s-1", doc="speed of sound (density from the EOS)",
               check=positive)
    p0 = Param(float, 3.0, units="Pa", doc="background pressure")

    def validate(self):
        if self.context.ndim != 2:
            raise ValueError("case.taylor_green is 2-D: expected pipeline.dimension = 2")

    def geometry(self):
        return Box(np.zeros(2), np.full(2, self.L), np.ones(2, bool)), self.L / self.nx

    def generate(self, ndim):
        dx = self.L / self.nx
        r = lattice((self.nx, self.nx), dx, (0.0, 0.0))
        u = taylor_green_velocity(r, self.L, self.U0)
        k2 = 4 * np.pi / self.L
        p = self.p0 + self.rho0 * self.U0**2 / 4 * (np.cos(k2 * r[:, 0]) + np.cos(k2 * r[:, 1]))
        rho_dev = (p - self.p0) / self.c0**2
        rho = self.rho0 + rho_dev
        m = rho * dx * dx
        box = Box(np.zeros(2), np.full(2, self.L), np.ones(2, bool))
        return ParticleSet(r, u, rho, m, dx, box, rho0=self.rho0, rho_dev=rho_dev)
