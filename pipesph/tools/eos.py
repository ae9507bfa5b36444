"""Equations of state (pointwise): linear with background pressure (default) and Tait."""
from __future__ import annotations

import math

import numba

from ..engine.tool import Tool
from ..engine.tool_parameters import Param, positive


@numba.njit(cache=True)
def linear_pressure(rho_dev, p, c0, p0):
    """p = p0 + c0^2 (rho - rho0) from the deviation rho_dev = rho - rho0. (N,) arrays."""
    c2 = c0 * c0
    for i in range(rho_dev.size):
        p[i] = p0 + c2 * rho_dev[i]


@numba.njit(cache=True)
def tait_pressure(rho_dev, p, rho0, c0, p0, gamma):
    """p = p0 + rho0 c0^2 / gamma ((rho/rho0)^gamma - 1) from the deviation rho_dev = rho - rho0,
    as expm1(gamma log1p(rho_dev/rho0)): no cancellation near rho0 (float32 keeps 1e-7)."""
    b = rho0 * c0 * c0 / gamma
    for i in range(rho_dev.size):
        p[i] = p0 + b * math.expm1(gamma * math.log1p(rho_dev[i] / rho0))


class PressureEOS(Tool):
    """An equation of state: writes the pressure p [Pa] from the density deviation."""

    writes = ("p",)
    c0 = Param(float, units="m s-1", doc="numerical speed of sound", check=positive)
    p0 = Param(float, 0.0, units="Pa", doc="background pressure")


class LinearEOS(PressureEOS):
    """Linear equation of state p = p0 + c0^2 (rho - rho0), from the stored deviation rho_dev."""

    name = "eos.linear"
    reads = ("rho_dev",)

    def run(self, access):
        linear_pressure(access["rho_dev"], access["p"], self.c0, self.p0)


class TaitEOS(PressureEOS):
    """Tait equation of state p = p0 + rho0 c0^2/gamma ((rho/rho0)^gamma - 1)."""

    name = "eos.tait"
    reads = ("rho_dev", "rho0")
    gamma = Param(float, 7.0, doc="polytropic exponent", check=positive)

    def run(self, access):
        tait_pressure(access["rho_dev"], access["p"], access["rho0"], self.c0, self.p0, self.gamma)
