"""Energy analysis (paper Secs. 2.3-3): energies, powers, the a-posteriori balance, residuals.

What is booked. Energies at t_{n+1}: E_k = sum m |u|^2 / 2, E_c = sum m e(rho) (the internal
energy of the linear EOS, with its p0 term), E_p (gravity), E_mu = -int P_mu dt (dissipated),
and E_total = E_k + E_p + E_c + E_mu; dE* = (E - E(0)) / E_k(0) (Eq. 60). Powers at the
extended midpoint t* = t_n + dt/2 (Eqs. 10-20): P_k = sum m u . <du/dt>, P_c = sum m p/rho^2
<drho/dt>, P_g, P_mu, P_gradgamma = -sum V p u . <grad gamma>. The discrete balance of the
step (Eqs. 21-39): P_k^{n*} = sum m u* . Du/Dt = (E_k^{n+1} - E_k^n)/dt exactly, P_c^{n*} its
compressible analogue, P_Dt = P_k^{n*} - P_k + P_c^{n*} - P_c the power of the time
integration, and ``balance_error`` = P_k^{n*} + P_g + P_c^{n*} - P_mu - P_Dt - (k - 2)
P_gradgamma, zero to round-off with the built-in terms: a term a plugin adds to the rates
(a force, a diffusion) appears there as exactly its own power, which the plugin books beside
the balance (e.g. delta-SPH's P_delta). Residuals: R_Dt = sum |m u.(Du/Dt - <du/dt>)| +
|m p/rho^2 (Drho/Dt - <drho/dt>)| (Eq. 50), R_gradgamma = sum |V p u . <grad gamma>| (Eq. 51),
both also per unit c0 E_k(0) / L (R*, Eq. 61); per particle e_gradgamma (Eq. 52).

How. Usable with any scheme that follows the protocol: it leaves the step's increments
``Dr_Dt``, ``Du_Dt``, ``Drho_Dt`` and the start state ``r_n``, ``u_n``, ``rho_dev_n``. The
analysis block (``pipesph:common/wcsph.toml``) runs on a scratch copy of the state
(``state.on_copy``): ``analysis.extend_midpoint`` moves the copy to t*, the rates are
evaluated there (one extra evaluation per analysed step), ``analysis.balance`` books every
term; its scalars and ``e_gradgamma`` come back, the live state never moves.
"""
from __future__ import annotations

import numba
import numpy as np

from ..engine.standard import resolve
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, non_negative, positive
from ..engine.variables import Field, Scalar
from .rates import check_gravity, gravity_param, gravity_ramp_param, gravity_vector
from .schemes import INCREMENTS, STATE, advance_density, axpy, flat

RHO_DEV_NEW = Field("rho_dev_new", units="kg m-3", doc="density deviation at t_{n+1}")
E_K0 = Scalar("E_k0", units="J", doc="initial kinetic energy E_k(0)")
ANALYSIS_EVALUATIONS = Scalar("analysis_evaluations", units="1", dtype="int64",
                              doc="rate evaluations made by the analysis")


def _s(name, units, doc):
    return Scalar(name, units=units, doc=doc)


ENERGY_SCALARS = (
    _s("E_k", "J", "kinetic energy"), _s("E_p", "J", "potential energy (the same as E_g)"),
    _s("E_g", "J", "gravitational potential energy -sum m g(t) . r (fluid; r = 0 the floor)"),
    _s("E_c", "J", "compressibility (internal) energy"),
    _s("E_total", "J", "total energy E_k + E_p + E_c + E_mu"),
    _s("dE_total_star", "1", "relative change of total energy (E - E(0))/E_k(0) (Eq. 60)"),
    _s("dE_k_star", "1", "relative change of kinetic energy (Eq. 60)"),
)
BALANCE_SCALARS = (
    _s("P_k", "W", "kinetic power <P_k> at t*"), _s("P_c", "W", "compressibility power <P_c> at t*"),
    _s("P_g", "W", "gravity power at t*"), _s("P_mu", "W", "viscous power <P_mu> at t*"),
    _s("P_gradgamma", "W", "grad(gamma) power <P_gradgamma> at t*"),
    _s("P_k_nstar", "W", "discrete kinetic power P_k^{n*} (Eq. 38)"),
    _s("P_c_nstar", "W", "discrete compressibility power P_c^{n*}"),
    _s("P_Du_Dt", "W", "kinetic part of P_Dt"), _s("P_Drho_Dt", "W", "compressibility part of P_Dt"),
    _s("P_Dt", "W", "time-integration power P_Dt"),
    _s("P_c_quad", "W", "(E_c^{n+1} - E_c^n)/dt - P_c^{n*}: midpoint-rule error of E_c"),
    _s("P_g_pos", "W", "(E_g^{n+1} - E_g^n)/dt - P_g: the position update's and the gravity "
                       "ramp's share of the gravity work"),
    _s("balance_error", "W", "P_k^{n*} + P_g + P_c^{n*} - P_mu - P_Dt - (k-2) P_gradgamma (Eq. 38)"),
    _s("R_dt", "W", "time-integration residual R_Dt (Eq. 50)"),
    _s("R_gradgamma", "W", "grad(gamma) residual R_gradgamma (Eq. 51)"),
    _s("R_dt_star", "1", "R_Dt L / (c0 E_k(0)) (Eq. 61)"),
    _s("R_gradgamma_star", "1", "R_gradgamma L / (c0 E_k(0)) (Eq. 61)"),
    _s("E_mu", "J", "viscous dissipated energy -int P_mu dt"),
    _s("t_mid", "s", "time t* of the analysed midpoint state"),
)


def internal_energy(rho, rho0: float, c0: float, p0: float) -> np.ndarray:
    """e(rho) of the linear EOS [J kg-1], written to avoid cancellation near rho0."""
    return internal_energy_of_deviation(np.asarray(rho, dtype=np.float64) - rho0, rho0, c0, p0)


def internal_energy_of_deviation(rho_dev, rho0: float, c0: float, p0: float) -> np.ndarray:
    """e(rho0 + rho_dev) [J kg-1] from the deviation itself (no rounding of rho)."""
    z = np.asarray(rho_dev, dtype=np.float64) / rho0
    return c0 * c0 * (np.log1p(z) - z / (1.0 + z)) + p0 / rho0 * z / (1.0 + z)


def compressibility_energy(m, rho_dev, rho0, c0, p0) -> float:
    """E_c = sum m e(rho) from the density deviations rho_dev = rho - rho0 [J]."""
    return float(np.dot(np.asarray(m, dtype=np.float64),
                        internal_energy_of_deviation(rho_dev, rho0, c0, p0)))


def fluid_rows(a):
    """Index of the fluid particles (``kind`` 0) for masking, or a full slice when every
    particle is fluid (no copy, the sums unchanged to the bit)."""
    kind = a["kind"]
    return slice(None) if not kind.any() else kind == 0


def gravity_energy(m, r, g) -> float:
    """E_g = -sum m g . r [J] (m (N,), r (N, d), g (d,))."""
    return -float(np.dot(np.asarray(m, np.float64), np.asarray(r, np.float64) @ np.asarray(g)))


def kinetic_energy(m, u) -> float:
    u = np.asarray(u, dtype=np.float64)
    return float(0.5 * np.dot(np.asarray(m, dtype=np.float64), np.einsum("ij,ij->i", u, u)))


class Energies(Tool):
    """Energies E_k, E_p, E_c (with the p0 term), E_total and their relative changes (Eq. 60)."""

    name = "analysis.energies"
    reduction = True
    reduces_across_ranks = True
    observer = True
    c0 = Param(float, units="m s-1", doc="speed of sound", check=positive)
    p0 = Param(float, 0.0, units="Pa", doc="background pressure")
    gravity = gravity_param()
    gravity_ramp = gravity_ramp_param()
    dissipation = Param(bool, False, doc="add the dissipated energy E_mu (needs the analysis)")

    def validate(self):
        check_gravity(self)

    def inputs(self):
        ramp = ("t",) if self.gravity_ramp > 0 else ()
        base = resolve(("m", "u", "rho_dev", "rho0", "kind")
                       + (("r",) + ramp if self.gravity else ()))
        if self.dissipation:
            base += (_s("E_mu", "J", "viscous dissipated energy -int P_mu dt"),)
        return base

    def outputs(self):
        return ENERGY_SCALARS + (E_K0, _s("E_total0", "J", "initial total energy"),
                                 _s("E_k_initial", "J", "E_k at the first energy record"))

    def run(self, a):
        fluid = fluid_rows(a)
        m = a["m"][fluid]
        e_k = kinetic_energy(m, a["u"][fluid])
        e_p = 0.0
        if self.gravity:
            t = float(a["t"]) if self.gravity_ramp > 0 else 0.0
            g = gravity_vector(self.gravity, a.ndim, np.float64, t, self.gravity_ramp)
            e_p = gravity_energy(m, a["r"][fluid], g)
        e_c = compressibility_energy(m, a["rho_dev"][fluid], a["rho0"], self.c0, self.p0)
        e_k, e_p, e_c = a.comm.sum(e_k, e_p, e_c)
        e_mu = a["E_mu"] if self.dissipation else 0.0
        total = e_k + e_p + e_c + e_mu
        if not a.has("E_k0"):
            a["E_k0"] = e_k
        if not a.has("E_total0"):
            a["E_total0"] = total
            a["E_k_initial"] = e_k
        ref = a["E_k0"] if a["E_k0"] > 0 else 1.0
        a["E_k"], a["E_p"], a["E_c"], a["E_total"] = e_k, e_p, e_c, total
        a["E_g"] = e_p
        a["dE_total_star"] = (total - a["E_total0"]) / ref
        a["dE_k_star"] = (e_k - a.get("E_k_initial", e_k)) / ref


class ExtendMidpoint(Tool):
    """Move the (scratch copy of the) state to the extended midpoint f~* = f^n + dt/2 Df/Dt,
    keeping the t_{n+1} density deviation as rho_dev_new (for E_c^{n+1} in the balance)."""

    name = "analysis.extend_midpoint"
    moves_state = "t*"
    stage_offset = 0.5
    reads = ("r_n", "u_n", "rho_dev_n") + INCREMENTS + ("dt", "rho0")
    writes = STATE + (RHO_DEV_NEW,)

    def run(self, a):
        a["rho_dev_new"] = a["rho_dev"]
        half = a.real.type(0.5 * a["dt"])
        for f, f0, d in (("r", "r_n", "Dr_Dt"), ("u", "u_n", "Du_Dt")):
            axpy(flat(a[f]), flat(a[f0]), flat(a[d]), half)
        advance_density(a["rho"], a["rho_dev"], a["rho_dev_n"], a["Drho_Dt"], half,
                        a.real.type(a["rho0"]))


@numba.njit(cache=True)
def balance_sums(m, u, rho, p, du_dt, drho_dt, grad_gamma, lap_u, Du, Drho, g, mu, dt,
                 e_gradgamma, kind):
    """Sums of the discrete balance at the extended midpoint (all (N,) / (N, d) arrays), over
    the fluid particles (``kind`` 0: walls carry no kinetic or internal energy).

    Returns (P_k, P_c, P_g, P_mu, P_gradgamma, P_k_nstar, P_c_nstar, P_Du, P_Drho, R_dt,
    R_gradgamma); adds dt (p/rho) u.grad(gamma) to e_gradgamma.
    """
    n, d = u.shape
    pk = pc = pg = pmu = pgg = pkn = pcn = pdu = pdrho = rdt_u = rdt_rho = rgg = 0.0
    for i in range(n):
        if kind[i] != 0:
            continue
        w = p[i] / (rho[i] * rho[i])
        ua = 0.0
        uD = 0.0
        ugg = 0.0
        ug = 0.0
        ulap = 0.0
        for k in range(d):
            ua += u[i, k] * du_dt[i, k]
            uD += u[i, k] * Du[i, k]
            ugg += u[i, k] * grad_gamma[i, k]
            ug += u[i, k] * g[k]
            if mu != 0.0:
                ulap += u[i, k] * lap_u[i, k]
        vol = m[i] / rho[i]
        pk += m[i] * ua
        pc += m[i] * w * drho_dt[i]
        pg -= m[i] * ug
        pmu += vol * mu * ulap
        pgg -= vol * p[i] * ugg
        pkn += m[i] * uD
        pcn += m[i] * w * Drho[i]
        pdu += m[i] * (uD - ua)
        pdrho += m[i] * w * (Drho[i] - drho_dt[i])
        rdt_u += abs(m[i] * (uD - ua))
        rdt_rho += abs(m[i] * w * (Drho[i] - drho_dt[i]))
        rgg += abs(vol * p[i] * ugg)
        e_gradgamma[i] += dt * p[i] / rho[i] * ugg
    return pk, pc, pg, pmu, pgg, pkn, pcn, pdu, pdrho, rdt_u + rdt_rho, rgg


class Balance(Tool):
    """Book the step's energy balance at t* (Eqs. 38, 50-52) on the extended midpoint state.

    Needs the rates evaluated on that state (``du_dt``, ``drho_dt``, ``grad_gamma``, and
    ``lap_u`` when viscous). Also accumulates E_mu and the per-particle e_gradgamma.
    """

    name = "analysis.balance"
    reduction = True
    reduces_across_ranks = True
    #: the step's start, its increments and the t_{n+1} density are read on purpose
    other_states = ("u_n", "rho_dev_n", "rho_dev_new", "Du_Dt", "Drho_Dt", "e_gradgamma",
                    "r_n", "Dr_Dt")
    k = Param(float, 2.0, doc="weight of the p grad(gamma) term (as in sph.rates)")
    nu = Param(float, 0.0, units="m2 s-1", doc="kinematic viscosity (as in sph.rates)",
               check=non_negative)
    c0 = Param(float, units="m s-1", doc="speed of sound", check=positive)
    p0 = Param(float, 0.0, units="Pa", doc="background pressure")
    gravity = gravity_param()
    gravity_ramp = gravity_ramp_param()
    length = Param(float, 1.0, units="m", doc="length scale L of R* = R L / (c0 E_k(0))",
                   check=positive)

    def validate(self):
        check_gravity(self)

    def setup(self, state):
        state.scalars.setdefault("E_mu", 0.0)  # nothing dissipated at t = 0

    def inputs(self):
        names = ("m", "u", "rho", "p", "du_dt", "drho_dt", "grad_gamma", "Du_Dt", "Drho_Dt",
                 "u_n", "rho_dev_n", RHO_DEV_NEW, "dt", "t", "rho0", "kind")
        gravity = ("r_n", "Dr_Dt") if self.gravity else ()
        return resolve(names + (("lap_u",) if self.nu > 0 else ()) + gravity)

    def outputs(self):
        return BALANCE_SCALARS + resolve(("e_gradgamma",)) + (E_K0, ANALYSIS_EVALUATIONS)

    def run(self, a):
        real = a.real
        dt = a["dt"]
        t = float(a["t"])  # the rates of the analysed state saw g at the step's end time
        g = gravity_vector(self.gravity, a.ndim, real, t, self.gravity_ramp)
        lap = a["lap_u"] if self.nu > 0 else a["du_dt"]
        sums = balance_sums(a["m"], a["u"], a["rho"], a["p"], a["du_dt"], a["drho_dt"],
                            a["grad_gamma"], lap, a["Du_Dt"], a["Drho_Dt"], g,
                            real.type(self.nu * a["rho0"]), real.type(dt), a["e_gradgamma"],
                            a["kind"])
        fluid = fluid_rows(a)
        m = a["m"][fluid]
        ec_new = compressibility_energy(m, a["rho_dev_new"][fluid], a["rho0"], self.c0, self.p0)
        ec_old = compressibility_energy(m, a["rho_dev_n"][fluid], a["rho0"], self.c0, self.p0)
        p_g_pos = 0.0
        if self.gravity:  # (E_g^{n+1} - E_g^n)/dt - P_g: position update and ramp
            r_n = np.asarray(a["r_n"][fluid], np.float64)
            dr = np.asarray(a["Dr_Dt"][fluid], np.float64)
            g1 = gravity_vector(self.gravity, a.ndim, np.float64, t, self.gravity_ramp)
            g0 = gravity_vector(self.gravity, a.ndim, np.float64, t - dt, self.gravity_ramp)
            mu_star = np.asarray(a["u"][fluid], np.float64)
            m64 = np.asarray(m, np.float64)
            p_g_pos = (-float(np.dot(m64, dr @ g1 - mu_star @ g1))
                       - float(np.dot(m64, r_n @ ((g1 - g0) / dt))))
        pk, pc, pg, pmu, pgg, pkn, pcn, pdu, pdrho, rdt, rgg, ec_new, ec_old, p_g_pos = \
            a.comm.sum(*sums, ec_new, ec_old, p_g_pos)
        if not a.has("E_k0"):
            a["E_k0"] = a.comm.sum(kinetic_energy(m, a["u_n"][fluid]))
        ek0 = a["E_k0"] if a["E_k0"] > 0 else 1.0
        star = self.length / (self.c0 * ek0)
        p_dt = pdu + pdrho
        values = {
            "P_k": pk, "P_c": pc, "P_g": pg, "P_mu": pmu, "P_gradgamma": pgg,
            "P_k_nstar": pkn, "P_c_nstar": pcn, "P_Du_Dt": pdu, "P_Drho_Dt": pdrho,
            "P_Dt": p_dt, "P_c_quad": (ec_new - ec_old) / dt - pcn, "P_g_pos": p_g_pos,
            "balance_error": pkn + pg + pcn - pmu - p_dt - (self.k - 2.0) * pgg,
            "R_dt": rdt, "R_gradgamma": rgg, "R_dt_star": rdt * star,
            "R_gradgamma_star": rgg * star,
            "E_mu": a.get("E_mu", 0.0) - pmu * dt,
            "t_mid": a["t"] - 0.5 * dt,
            "analysis_evaluations": a.get("analysis_evaluations", 0) + 1,
        }
        for key, value in values.items():
            a[key] = value
