"""Energy booked through the walls, and the run-time penetration check.

``walls.balance`` runs in the energy analysis after ``analysis.balance`` (on the state t*)
and sums the per-particle wall powers of ``walls.power`` over the fluid:

* ``P_wall`` = -sum_f sum_w V_f V_w (p_w u_f + p_f u_div_w) . grad W_fw [W]: the power of the
  wall pressure terms that the bulk identity of the balance does not cover; with walls,
  ``balance_error`` equals it (to round-off), and ``balance_error_walls`` = balance_error -
  P_wall is what closes (docs/walls.md, "Energy through the walls");
* ``P_wall_mu``: the walls' share of the viscous power P_mu (already in P_mu and E_mu);
* ``P_wall_ext`` = sum u_w . (pressure + viscous pair forces on the fluid): the work of the
  prescribed wall motion (zero for fixed walls; the lid's energy input);
* ``P_wall_ext_mu``: its viscous part; ``D_mu = P_wall_ext_mu - P_mu`` is the whole viscous
  dissipation (fluid-fluid pairs and fluid-wall pairs), what a moving lid's input equals
  at steady state;
* ``R_wall`` = sum_f |V_f sum_w V_w p_w u_f . grad W_fw|, and R_wall* = R_wall L/(c0 E_k(0)).

``walls.penetration`` counts the fluid particles behind a wall surface every step; any count
stops the run (exit status 3) naming the time and the count.
"""
from __future__ import annotations

import numba
import numpy as np

from pipesph import Param, Scalar, SimulationDiverged, Tool, non_negative, positive

from .state import WALL_NORMAL
from .terms import WALL_POWER, WALL_POWER_EXT, WALL_POWER_EXT_MU, WALL_POWER_MU, WALL_Q

#: the powers [W] in series.nc whose time integral is E_total's change in a wall run: the
#: scheme's P_Dt, the walls' pressure power, the EOS's quadratic remainder and gravity's
#: positional term (docs/outputs.md); an explicit scheme adds ``balance_error_walls``
BOOKED_POWERS = ("P_Dt", "P_wall", "P_c_quad", "P_g_pos")


def booked_energy_change(series, *extra: str):
    """(E_total(t_n) - E_total(0), the integral of :data:`BOOKED_POWERS` and ``extra`` up
    to t_n) [J], (n_records - 1,) each, from an open series.nc (xarray Dataset): each
    record's powers times its dt, summed over the records after the first."""
    powers = sum(series[name].values[1:] for name in BOOKED_POWERS + tuple(extra))
    drift = (series["E_total"] - series["E_total"][0]).values[1:]
    return drift, np.cumsum(powers * series["dt"].values[1:])


def _s(name, units, doc):
    return Scalar(name, units=units, doc=doc)


WALL_SCALARS = (
    _s("P_wall", "W", "power of the wall pressure terms on the fluid at t*: "
                      "-sum V_f V_w (p_w u_f + p_f u_div_w) . grad W_fw"),
    _s("P_wall_mu", "W", "viscous power of the walls on the fluid at t* (part of P_mu)"),
    _s("P_wall_ext", "W", "work rate of the prescribed wall motion on the fluid at t*"),
    _s("P_wall_ext_mu", "W", "viscous part of P_wall_ext"),
    _s("D_mu", "W", "viscous dissipation of every pair, fluid-wall ones included: "
                    "P_wall_ext_mu - P_mu (>= 0)"),
    _s("R_wall", "W", "wall pressure residual sum_f |V_f sum_w V_w p_w u_f . grad W_fw|"),
    _s("R_wall_star", "1", "R_wall L / (c0 E_k(0))"),
    _s("balance_error_walls", "W", "balance_error - P_wall: the balance with walls, zero "
                                   "to round-off"),
)


class WallBalance(Tool):
    """Book the energy exchanged with the walls at t* (module docstring), fluid only."""

    name = "walls.balance"
    reduction = True
    reduces_across_ranks = True
    reads = ("kind", Scalar("balance_error", units="W"), Scalar("E_k0", units="J"),
             Scalar("P_mu", units="W"), WALL_POWER, WALL_POWER_EXT, WALL_POWER_MU, WALL_Q,
             WALL_POWER_EXT_MU)
    writes = WALL_SCALARS
    #: the live state takes the per-particle powers from the analysis copy: particles.nc
    #: shows the powers that were booked (at t*), and the integration's rate evaluations
    #: skip the walls.power term (nothing reads it there: pipesph.engine.liveness)
    keeps_from_copy = (WALL_POWER, WALL_POWER_EXT, WALL_POWER_MU, WALL_Q, WALL_POWER_EXT_MU)
    c0 = Param(float, units="m s-1", doc="speed of sound", check=positive)
    length = Param(float, 1.0, units="m", doc="length scale L of R*", check=positive)

    def run(self, a):
        fluid = a["kind"] == 0
        p_wall, r_wall, p_mu, p_ext, p_ext_mu = a.comm.sum(
            float(np.sum(a["wall_power"][fluid], dtype=np.float64)),
            float(np.sum(np.abs(a["wall_q"][fluid]), dtype=np.float64)),
            float(np.sum(a["wall_power_mu"][fluid], dtype=np.float64)),
            float(np.sum(a["wall_power_ext"][fluid], dtype=np.float64)),
            float(np.sum(a["wall_power_ext_mu"][fluid], dtype=np.float64)))
        ek0 = a["E_k0"] if a["E_k0"] > 0 else 1.0
        a["P_wall"] = p_wall
        a["P_wall_mu"] = p_mu
        a["P_wall_ext"] = p_ext
        a["P_wall_ext_mu"] = p_ext_mu
        a["D_mu"] = p_ext_mu - float(a["P_mu"])
        a["R_wall"] = r_wall
        a["R_wall_star"] = r_wall * self.length / (self.c0 * ek0)
        a["balance_error_walls"] = float(a["balance_error"]) - p_wall


def inner_box(r_wall: np.ndarray, normal: np.ndarray, dx: float):
    """The tank's inside (lo, hi) (d,) from its wall particles: along each axis, the surface
    of the walls facing +axis (normal component > 1/2) is dx/2 above their outermost layer,
    likewise for -axis; +-inf where there is no wall (an open top)."""
    kind = np.ones(len(r_wall), dtype=np.int64)
    return _inner_box(np.ascontiguousarray(r_wall), kind, np.ascontiguousarray(normal), dx)


@numba.njit(cache=True)
def _inner_box(r, kind, normal, dx):
    """:func:`inner_box` over the rows with kind != 0 of (N, d) ``r`` and ``normal``."""
    d = r.shape[1]
    lo = np.full(d, -np.inf)
    hi = np.full(d, np.inf)
    for k in range(r.shape[0]):
        if kind[k] == 0:
            continue
        for a in range(d):
            if normal[k, a] > 0.5:
                lo[a] = max(lo[a], r[k, a] + 0.5 * dx)
            elif normal[k, a] < -0.5:
                hi[a] = min(hi[a], r[k, a] - 0.5 * dx)
    return lo, hi


@numba.njit(cache=True)
def _behind(r, kind, lo, hi, slack):
    """(deepest distance [m] of a fluid row behind the inside's surfaces (0: none), fluid rows
    farther behind than ``slack``)."""
    deepest = 0.0
    count = 0
    for k in range(r.shape[0]):
        if kind[k] != 0:
            continue
        depth = 0.0
        for a in range(r.shape[1]):
            depth = max(depth, lo[a] - r[k, a], r[k, a] - hi[a])
        deepest = max(deepest, depth)
        if depth > slack:
            count += 1
    return deepest, count


class Penetration(Tool):
    """Fluid particles behind a wall surface (outside the tank's inside, found from the wall
    particles and their normals): ``n_penetrated`` every step; the run stops (diverged, exit
    status 3) at the first step with any, naming the time and the count."""

    name = "walls.penetration"
    observer = True
    reduces_across_ranks = True
    reads = ("kind", "r", "t", "step", "dx", WALL_NORMAL)
    writes = (Scalar("n_penetrated", units="1", dtype="int64",
                     doc="fluid particles behind a wall surface (beyond the tolerance)"),
              Scalar("penetration_depth", units="1",
                     doc="largest distance of a fluid particle behind a wall surface, over "
                         "dx (0: none behind)"))
    tolerance = Param(float, 0.0, doc="distance behind the surface that still counts as in "
                                      "front, in units of dx", check=non_negative)

    def run(self, a):
        kind, r = a["kind"], a["r"]
        dx = float(a["dx"])
        lo, hi = _inner_box(r, kind, a["wall_normal"], dx)
        comm = a.comm
        if comm.distributed:  # every rank holds some of the walls
            boxes = comm.allgather((lo, hi))
            lo = np.max([b[0] for b in boxes], axis=0)
            hi = np.min([b[1] for b in boxes], axis=0)
        deepest, mine = _behind(r, kind, lo, hi, self.tolerance * dx)
        a["penetration_depth"] = comm.max(float(deepest)) / dx
        count = int(comm.sum(float(mine)))
        a["n_penetrated"] = count
        if count:
            raise SimulationDiverged(
                f"{count} fluid particle(s) crossed a wall surface at step {a['step']}, "
                f"t = {float(a['t']):.6g} s, the deepest {a['penetration_depth']:.3g} dx behind it "
                f"(the tank's inside is {lo.tolist()}..{hi.tolist()}; tolerance "
                f"{self.tolerance:g} dx); a smaller time step may help")
