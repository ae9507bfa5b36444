"""The wall particles' state, rebuilt before every rate evaluation (Adami et al. 2012).

For every wall particle w, from the fluid sums of ``walls.extrapolation``:

    p_w     = (sum_f p_f W_wf + (g - a_w) . sum_f rho_f r_wf W_wf) / S_w    (Eq. 27)
    rho_w   = rho0 + (p_w - p0) / c0^2         (the inverse linear EOS, Eq. 28)
    u~_w    = sum_f u_f W_wf / S_w               (Eq. 22)
    ug_w    = 2 u_w - u~_w                      (no-slip, Eq. 23)
            = u~_w - 2 ((u~_w - u_w) . n) n     (free-slip: the normal part reflected)

with S_w = sum_f W_wf; a wall particle with no fluid in range (S_w below ``eps`` times the
kernel's value at zero) keeps p_w = p0 and ug_w = u_w. With ``clamp``, p_w >= p0 (no suction
of the fluid towards a wall: the free-surface flows' safeguard). The prescribed wall velocity u_w is
the wall's ``u``; the continuity sum sees ``u_div``, u_w in full (``continuity = "full"``)
or its normal part (u_w . n) n (``"normal"``: a flat wall moving along itself, a lid, is
then a resting wall to the continuity equation, also at its ends, where a jump of the full
velocity would be a source or sink of mass; not where the normals are diagonal, as at a
tank's corner blocks); ``u_ghost`` is what the viscous sum sees
(u itself on fluid particles, in both). Gravity g(t) carries the same ramp as the rates.
"""
from __future__ import annotations

import numba

from pipesph import Param, Tool, non_negative, positive, vector
from pipesph.engine.standard import resolve
from pipesph.physics.gravity import gravity_at

from .terms import U_DIV, U_GHOST, WALL_P, WALL_RHO_R, WALL_SHEPARD, WALL_U

WALL_NORMAL = vector("wall_normal", units="1",
                     doc="unit normal of a wall particle, into the fluid (0 on fluid particles)")
SLIPS = ("no-slip", "free-slip")
CONTINUITY = ("full", "normal")


@numba.njit(cache=True)
def wall_state(kind, S, pW, rhoRW, uW, u, normal, g, s_min, rho0, c0, p0, free_slip, clamp,
               normal_only, p, rho, rho_dev, u_ghost, u_div):
    """Overwrite p, rho, rho_dev of the wall rows; u_ghost and u_div of every row (u on
    fluid rows)."""
    n, d = u.shape
    inv_c2 = 1.0 / (c0 * c0)
    for i in range(n):
        if kind[i] == 0:
            for a in range(d):
                u_ghost[i, a] = u[i, a]
                u_div[i, a] = u[i, a]
            continue
        if normal_only:
            wn = 0.0
            for a in range(d):
                wn += u[i, a] * normal[i, a]
            for a in range(d):
                u_div[i, a] = wn * normal[i, a]
        else:
            for a in range(d):
                u_div[i, a] = u[i, a]
        s = S[i]
        if s > s_min:
            gr = 0.0
            for a in range(d):
                gr += g[a] * rhoRW[i, a]
            pw = (pW[i] + gr) / s
            un = 0.0
            for a in range(d):
                un += (uW[i, a] / s - u[i, a]) * normal[i, a]
            for a in range(d):
                ut = uW[i, a] / s
                if free_slip:
                    u_ghost[i, a] = ut - 2.0 * un * normal[i, a]
                else:
                    u_ghost[i, a] = 2.0 * u[i, a] - ut
        else:
            pw = p0
            for a in range(d):
                u_ghost[i, a] = u[i, a]
        if clamp and pw < p0:
            pw = p0
        p[i] = pw
        rho_dev[i] = (pw - p0) * inv_c2
        rho[i] = rho0 + rho_dev[i]


class WallState(Tool):
    """Wall pressure, density and ghost velocity from the fluid (module docstring); runs
    after ``walls.extrapolation`` and before the sums that use them. Walls only."""

    name = "walls.state"
    reads = ("kind", "u", "rho0", "kernel", "h", WALL_NORMAL, WALL_SHEPARD, WALL_P,
             WALL_RHO_R, WALL_U)
    writes = ("p", "rho", "rho_dev", U_GHOST, U_DIV)
    c0 = Param(float, units="m s-1", doc="speed of sound (as the EOS)", check=positive)
    p0 = Param(float, 0.0, units="Pa", doc="background pressure (as the EOS)")
    gravity = Param(list, [], item_type=float, units="m s-2",
                    doc="gravity vector (as sph.rates; empty: none)")
    gravity_ramp = Param(float, 0.0, units="s", doc="gravity ramp time (as sph.rates)",
                         check=non_negative)
    slip = Param(str, "no-slip", choices=SLIPS,
                 doc="wall condition of the viscous term: 'no-slip' (ghost velocity "
                     "2 u_w - u~_w) or 'free-slip' (normal part reflected)")
    continuity = Param(str, "full", choices=CONTINUITY,
                       doc="the wall velocity the continuity sum sees: 'full' (u_w) or "
                           "'normal' ((u_w . n) n: a wall moving along itself compresses "
                           "nothing)")
    clamp = Param(bool, False, doc="p_w >= p0: no wall suction where the extrapolated "
                                   "pressure goes below the background (PySPH's "
                                   "ClampWallPressure; the wall power stays booked)")
    eps = Param(float, 1e-3, doc="S_w below eps W(0): no fluid in range (p_w = p0)",
                check=positive)

    def validate(self):
        if self.gravity and len(self.gravity) != self.context.ndim:
            raise ValueError(f"key 'gravity': expected {self.context.ndim} components, got "
                             f"{len(self.gravity)}")

    def inputs(self):
        ramp = resolve(("t",)) if self.gravity and self.gravity_ramp > 0 else ()
        return tuple(self.reads) + ramp

    def run(self, a):
        real = a.real
        d = a.ndim
        t = float(a["t"]) if self.gravity and self.gravity_ramp > 0 else 0.0
        g = gravity_at(self.gravity, t, self.gravity_ramp, d, real)
        w0 = float(a["kernel"].value(0.0, float(a["h"]), d))
        wall_state(a["kind"], a["wall_S"], a["wall_pW"], a["wall_rhoRW"], a["wall_uW"], a["u"],
                   a["wall_normal"], g, real.type(self.eps * w0), real.type(a["rho0"]),
                   real.type(self.c0), real.type(self.p0), self.slip == "free-slip", self.clamp,
                   self.continuity == "normal", a["p"], a["rho"], a["rho_dev"], a["u_ghost"],
                   a["u_div"])
