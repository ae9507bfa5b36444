"""Time-integration stages (spec Sec. 5) as tools: a scheme is a pipeline of these.

Every scheme ends with increments ``Dr_Dt``, ``Du_Dt``, ``Drho_Dt`` -- exactly the
a-posteriori "equivalent Euler" rates of the step -- and ``scheme.update`` applies them:
``f^{n+1} = f^n + dt Df/Dt``. The start-of-step state is kept in ``r_n``, ``u_n``, ``rho_n``.
"""
from __future__ import annotations

import numba
import numpy as np

from ..engine.errors import InnerLoopDiverged
from ..engine.standard import resolve
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, at_least, in_range, non_negative, positive
from ..engine.variables import Field, Scalar, vector

#: the scheme protocol's names: the state a stage moves, its copy at the start of the step,
#: and the step's increments
STATE = ("r", "u", "rho", "rho_dev")
START = ("r_n", "u_n", "rho_n", "rho_dev_n")
INCREMENTS = ("Dr_Dt", "Du_Dt", "Drho_Dt")
DU_DT_N = vector("du_dt_n", units="m s-2", doc="SPH acceleration at the start of the step")
DRHO_DT_N = Field("drho_dt_n", units="kg m-3 s-1", doc="SPH density rate at the step start")
LAMBDA = vector("lambda_u", units="m s-2", doc="implicit-midpoint acceleration iterate")
MU = Field("mu_rho", units="kg m-3 s-1", doc="implicit-midpoint density-rate iterate")


@numba.njit(cache=True)
def axpy(out, a, b, c):
    """out = a + c b on flat arrays (any shape, raveled)."""
    for i in range(out.size):
        out[i] = a[i] + c * b[i]


@numba.njit(cache=True)
def mean2(out, a, b):
    """out = (a + b) / 2 on flat arrays."""
    for i in range(out.size):
        out[i] = 0.5 * (a[i] + b[i])


@numba.njit(cache=True)
def advance_density(rho, rho_dev, rho_dev_start, rate, c, rho0):
    """rho_dev = rho_dev_start + c rate (the precise update), then rho = rho0 + rho_dev."""
    for i in range(rho.size):
        rho_dev[i] = rho_dev_start[i] + c * rate[i]
        rho[i] = rho0 + rho_dev[i]


def flat(arr: np.ndarray) -> np.ndarray:
    return arr.reshape(-1)


class StoreStart(Tool):
    """Keep the start-of-step state: r_n = r, u_n = u, rho_n = rho."""

    name = "scheme.store_start"
    marks_step_start = True
    reads = STATE
    writes = START

    def run(self, a):
        a["r_n"], a["u_n"], a["rho_n"] = a["r"], a["u"], a["rho"]
        a["rho_dev_n"] = a["rho_dev"]


class Update(Tool):
    """Final update f^{n+1} = f^n + dt Df/Dt for r, u and rho."""

    name = "scheme.update"
    moves_state = "t_{n+1}"
    stage_offset = 1.0
    reads = ("r_n", "u_n", "rho_dev_n") + INCREMENTS + ("dt", "rho0")
    writes = STATE

    def run(self, a):
        dt = a.real.type(a["dt"])
        for f, f0, d in (("r", "r_n", "Dr_Dt"), ("u", "u_n", "Du_Dt")):
            axpy(flat(a[f]), flat(a[f0]), flat(a[d]), dt)
        advance_density(a["rho"], a["rho_dev"], a["rho_dev_n"], a["Drho_Dt"], dt,
                        a.real.type(a["rho0"]))


class EulerIncrements(Tool):
    """Explicit Euler: Dr/Dt = u^n, Du/Dt = <du/dt>^n, Drho/Dt = <drho/dt>^n.

    ``position = "taylor"`` uses r += dt u + dt^2/2 a (AQUAgpusph's variant) instead.
    Also the initial guess of the implicit midpoint at the first step.
    """

    name = "euler.increments"
    reads = ("u", "du_dt", "drho_dt", "dt")
    writes = INCREMENTS
    position = Param(str, "velocity", choices=("velocity", "taylor"),
                     doc="position update: dt u, or dt u + dt^2/2 a")

    def run(self, a):
        a["Du_Dt"], a["Drho_Dt"] = a["du_dt"], a["drho_dt"]
        if self.position == "taylor":
            axpy(flat(a["Dr_Dt"]), flat(a["u"]), flat(a["du_dt"]), a.real.type(0.5 * a["dt"]))
        else:
            a["Dr_Dt"] = a["u"]


class HeunPredictor(Tool):
    """Heun predictor: keep the rates at n, then r = r^n + dt u^n, u = u^n + dt a^n, rho
    likewise."""

    name = "heun.predictor"
    moves_state = "stage"
    stage_offset = 1.0
    reads = ("r_n", "u_n", "rho_dev_n", "du_dt", "drho_dt", "dt", "rho0")
    writes = STATE + (DU_DT_N, DRHO_DT_N)

    def run(self, a):
        dt = a.real.type(a["dt"])
        a["du_dt_n"], a["drho_dt_n"] = a["du_dt"], a["drho_dt"]
        axpy(flat(a["r"]), flat(a["r_n"]), flat(a["u_n"]), dt)
        axpy(flat(a["u"]), flat(a["u_n"]), flat(a["du_dt"]), dt)
        advance_density(a["rho"], a["rho_dev"], a["rho_dev_n"], a["drho_dt"], dt,
                        a.real.type(a["rho0"]))


class HeunIncrements(Tool):
    """Heun corrector: increments are the means of the rates at n and at the predicted state."""

    name = "heun.increments"
    reads = ("u_n", "u", DU_DT_N, "du_dt", DRHO_DT_N, "drho_dt")
    writes = INCREMENTS

    def run(self, a):
        mean2(flat(a["Dr_Dt"]), flat(a["u_n"]), flat(a["u"]))
        mean2(flat(a["Du_Dt"]), flat(a["du_dt_n"]), flat(a["du_dt"]))
        mean2(flat(a["Drho_Dt"]), flat(a["drho_dt_n"]), flat(a["drho_dt"]))


class MidpointGuess(Tool):
    """Implicit midpoint, initial guess: lambda^0, mu^0 = the previous step's a-posteriori rates."""

    name = "midpoint.guess"
    reads = ("Du_Dt", "Drho_Dt")
    writes = (LAMBDA, MU)

    def run(self, a):
        a["lambda_u"], a["mu_rho"] = a["Du_Dt"], a["Drho_Dt"]


class MidpointStage(Tool):
    """Implicit midpoint stage: u = u^n + dt/2 lambda, rho = rho^n + dt/2 mu, r = r^n + dt/2 u."""

    name = "midpoint.stage"
    moves_state = "stage"
    stage_offset = 0.5
    reads = ("r_n", "u_n", "rho_dev_n", LAMBDA, MU, "dt", "rho0")
    writes = STATE

    def run(self, a):
        half = a.real.type(0.5 * a["dt"])
        axpy(flat(a["u"]), flat(a["u_n"]), flat(a["lambda_u"]), half)
        advance_density(a["rho"], a["rho_dev"], a["rho_dev_n"], a["mu_rho"], half,
                        a.real.type(a["rho0"]))
        axpy(flat(a["r"]), flat(a["r_n"]), flat(a["u"]), half)


@numba.njit(cache=True)
def relax(du_dt, drho_dt, lam, mu, f):
    """lambda = f a + (1-f) lambda;  mu = f drho + (1-f) mu."""
    n, d = lam.shape
    for i in range(n):
        for k in range(d):
            lam[i, k] = f * du_dt[i, k] + (1.0 - f) * lam[i, k]
        mu[i] = f * drho_dt[i] + (1.0 - f) * mu[i]


def bell_factor(m: int, iterations: int, f_max: float, f_end: float) -> float:
    """Eq. 59: f^m = f_max exp(-(m - M/2)^2 / sigma), sigma such that f^0 = f^M = f_end."""
    if f_end >= f_max:
        return f_max
    half = 0.5 * iterations
    sigma = half * half / np.log(f_max / f_end)
    return float(f_max * np.exp(-((m - half) ** 2) / sigma))


class MidpointRelax(Tool):
    """Implicit midpoint inner update of lambda (acceleration) and mu (density rate).

    ``solver``: ``"bell"`` -- the paper's relaxation lambda^{m+1} = f^m <du/dt> +
    (1 - f^m) lambda^m with the Gaussian bell f^m (Eq. 59), f^0 = f^M = f_end;
    ``"constant"`` -- f^m = ``factor`` (1: the plain fixed point); ``"anderson"`` -- Anderson
    acceleration with ``memory`` past iterates in the energy-weighted norm.
    The inner residual sum m (|u.(a - lambda^m)| + |p/rho^2 (drho - mu^m)|) [W], relative to
    the same sum with lambda^m = mu^m = 0, ends the loop (scalar ``inner_converged``) once
    below ``tolerance``; growth by ``divergence_factor`` over the first residual of the step,
    or a non-finite residual, stops the run as diverged.
    """

    name = "midpoint.relax"
    reduction = True  # the inner residual: one stage state
    reduces_across_ranks = True
    reads = ("m", "u", "p", "rho", "du_dt", "drho_dt", "step")
    solver = Param(str, "bell", choices=("bell", "constant", "anderson"), doc="inner policy")
    iterations = Param(int, 10, doc="M, the inner-iteration cap", check=at_least(1))
    f_max = Param(float, 1.0, doc="bell maximum", check=in_range(1e-6, 1.0))
    f_end = Param(float, 1e-2, doc="bell value at m = 0 and m = M", check=in_range(1e-12, 1.0))
    factor = Param(float, 1.0, doc="constant relaxation factor", check=in_range(1e-6, 1.0))
    tolerance = Param(float, 0.0, doc="relative residual that ends the loop (0: run all M)",
                      check=non_negative)
    memory = Param(int, 4, doc="Anderson memory (past iterates)", check=in_range(1, 20))
    c0 = Param(float, 1.0, units="m s-1", doc="speed of sound (Anderson's density weight)",
               check=positive)
    divergence_factor = Param(float, 1e6, doc="residual growth that counts as divergence",
                              check=positive)
    counter = Param(str, "inner_iteration", doc="scalar holding the iteration index m")

    def configure(self):
        d = self.context.ndim if self.context is not None else 2
        w = d + 1
        self._work = (Field("anderson_x", width=w, doc="weighted iterate (work)"),
                      Field("anderson_f", width=w, doc="weighted residual (work)"),
                      Field("anderson_x_prev", width=w, doc="previous iterate (work)"),
                      Field("anderson_f_prev", width=w, doc="previous residual (work)"),
                      Field("anderson_dx", width=w * self.memory, doc="iterate differences"),
                      Field("anderson_df", width=w * self.memory, doc="residual differences"))

    def inputs(self):
        anderson = resolve(("rho0",)) if self.solver == "anderson" else ()
        return self.reads + (Scalar(self.counter, dtype="int64"),) + anderson

    def outputs(self):
        base = (LAMBDA, MU, Scalar("inner_residual", units="W", doc="last inner residual"),
                Scalar("inner_residual_rel", units="1", doc="last inner residual, relative"),
                Scalar("inner_converged", units="1", doc="inner tolerance reached",
                       dtype="bool"),
                Scalar("inner_residual0", units="W", doc="first inner residual of the step"))
        return base + (self._work if self.solver == "anderson" else ())

    def factor_at(self, m: int) -> float:
        if self.solver == "bell":
            return bell_factor(m, self.iterations, self.f_max, self.f_end)
        return self.factor

    def run(self, a):
        m = a[self.counter]
        res, scale = a.comm.sum(*residual_only(a["m"], a["u"], a["p"], a["rho"], a["du_dt"],
                                               a["drho_dt"], a["lambda_u"], a["mu_rho"]))
        if self.solver == "anderson":
            self._anderson(a, m)
        else:
            relax(a["du_dt"], a["drho_dt"], a["lambda_u"], a["mu_rho"],
                  a.real.type(self.factor_at(m)))
        rel = res / scale if scale > 0 else 0.0
        if m == 0:
            a["inner_residual0"] = res
        first = a.get("inner_residual0", res)
        if not np.isfinite(res) or (first > 0 and res > self.divergence_factor * first):
            raise InnerLoopDiverged(
                f"implicit-midpoint inner loop diverged at step {a['step'] + 1} (iteration "
                f"{m}): residual {res:.3g} W against {first:.3g} W at the first iteration; "
                "lower the Courant number or use solver = \"anderson\"")
        a["inner_residual"], a["inner_residual_rel"] = res, rel
        a["inner_converged"] = bool(self.tolerance > 0 and rel < self.tolerance)

    def _anderson(self, a, m):
        from .anderson import (
            anderson_update,
            normal_equations,
            push_history,
            solve_gamma,
            weighted_residual,
        )

        weight = self.c0 / a["rho0"]
        x, f = a["anderson_x"], a["anderson_f"]
        weighted_residual(a["m"], a["du_dt"], a["drho_dt"], a["lambda_u"], a["mu_rho"], weight,
                          x, f)
        if m > 0:
            push_history(x, f, a["anderson_x_prev"], a["anderson_f_prev"], a["anderson_dx"],
                         a["anderson_df"], (m - 1) % self.memory)
        else:
            a["anderson_x_prev"], a["anderson_f_prev"] = x, f
        columns = min(m, self.memory)
        if columns:
            g, b = normal_equations(f, a["anderson_df"], columns)
            gamma = solve_gamma(a.comm.sum_array(g), a.comm.sum_array(b))
        else:
            gamma = np.zeros(0)
        anderson_update(x, f, a["anderson_dx"], a["anderson_df"], gamma, a["m"], weight,
                        a["lambda_u"], a["mu_rho"])


@numba.njit(cache=True)
def residual_only(m, u, p, rho, du_dt, drho_dt, lam, mu):
    """Inner residual sum m (|u.(a - lambda)| + |p/rho^2 (drho - mu)|) [W], and its scale
    (the same sum with lambda = mu = 0)."""
    n, d = u.shape
    res = 0.0
    scale = 0.0
    for i in range(n):
        w = p[i] / (rho[i] * rho[i])
        s1 = 0.0
        s2 = 0.0
        for k in range(d):
            s1 += u[i, k] * (du_dt[i, k] - lam[i, k])
            s2 += u[i, k] * du_dt[i, k]
        res += m[i] * (abs(s1) + abs(w * (drho_dt[i] - mu[i])))
        scale += m[i] * (abs(s2) + abs(w * drho_dt[i]))
    return res, scale


class MidpointIncrements(Tool):
    """Implicit midpoint end: Du/Dt = lambda^M, Drho/Dt = mu^M, Dr/Dt = u^n + dt/2 lambda^M."""

    name = "midpoint.increments"
    reads = ("u_n", LAMBDA, MU, "dt")
    writes = INCREMENTS

    def run(self, a):
        a["Du_Dt"], a["Drho_Dt"] = a["lambda_u"], a["mu_rho"]
        axpy(flat(a["Dr_Dt"]), flat(a["u_n"]), flat(a["lambda_u"]), a.real.type(0.5 * a["dt"]))



@numba.njit(cache=True)
def rk4_weigh(total, rate, w, first):
    """total = w rate (first stage) or total += w rate, on flat arrays."""
    for i in range(total.size):
        total[i] = w * rate[i] if first else total[i] + w * rate[i]


class RK4Stage(Tool):
    """Classical Runge-Kutta (RK4) stage s = 1..4: add w_s k_s to the increments, then move to
    the next stage point y_n + c dt k_s.

    k_s = (u, <du/dt>, <drho/dt>) at the current stage state; the weights are
    w = 1/6, 1/3, 1/3, 1/6 and the next points c = 1/2, 1/2, 1 (none after stage 4), so after
    stage 4 the increments Dr_Dt, Du_Dt, Drho_Dt are (k1 + 2 k2 + 2 k3 + k4)/6 and
    ``scheme.update`` completes the step. Four rate evaluations per step; fourth order.
    """

    name = "rk4.stage"
    moves_state = "stage"
    stage = Param(int, doc="stage number s = 1, 2, 3 or 4",
                  check=lambda v: None if v in (1, 2, 3, 4) else "1, 2, 3 or 4")

    WEIGHTS = {1: 1.0 / 6.0, 2: 1.0 / 3.0, 3: 1.0 / 3.0, 4: 1.0 / 6.0}
    NEXT = {1: 0.5, 2: 0.5, 3: 1.0, 4: 0.0}

    @property
    def stage_offset(self):
        """The next stage point's time, t_n + c dt (None after stage 4: no move)."""
        return self.NEXT[self.stage] or None

    def inputs(self):
        base = ("u", "du_dt", "drho_dt", "dt", "r_n", "u_n", "rho_dev_n", "rho0")
        return resolve(base + (INCREMENTS if self.stage > 1 else ()))

    def outputs(self):
        return resolve(INCREMENTS + (STATE if self.stage < 4 else ()))

    def run(self, a):
        w, first = a.real.type(self.WEIGHTS[self.stage]), self.stage == 1
        rk4_weigh(flat(a["Dr_Dt"]), flat(a["u"]), w, first)
        rk4_weigh(flat(a["Du_Dt"]), flat(a["du_dt"]), w, first)
        rk4_weigh(a["Drho_Dt"], a["drho_dt"], w, first)
        c = self.NEXT[self.stage]
        if c:
            step = a.real.type(c * a["dt"])
            axpy(flat(a["r"]), flat(a["r_n"]), flat(a["u"]), step)  # before u changes
            axpy(flat(a["u"]), flat(a["u_n"]), flat(a["du_dt"]), step)
            advance_density(a["rho"], a["rho_dev"], a["rho_dev_n"], a["drho_dt"], step,
                            a.real.type(a["rho0"]))
