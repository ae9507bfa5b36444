"""Blow-up detection: stop within one step on non-finite or unphysical states."""
from __future__ import annotations

import numba
import numpy as np

from ..engine.errors import SimulationDiverged
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, positive
from ..engine.variables import Scalar
from .schemes import START

#: what saving the last good state (the start of the step) reads
LAST_GOOD = ("r", "u", "rho", "m", "id") + START + ("t", "dt", "step")


@numba.njit(cache=True)
def first_bad(r, u, rho, rho_lo, rho_hi):
    """Index of the first particle with a non-finite r/u/rho or rho outside [lo, hi]; -1 if none.
    Returns (index, code): code 0 position, 1 velocity, 2 density not finite, 3 out of range."""
    n, d = r.shape
    for i in range(n):
        for k in range(d):
            if not np.isfinite(r[i, k]):
                return i, 0
            if not np.isfinite(u[i, k]):
                return i, 1
        if not np.isfinite(rho[i]):
            return i, 2
        if rho[i] < rho_lo or rho[i] > rho_hi:
            return i, 3
    return -1, -1


_WHAT = ("position is not finite", "velocity is not finite", "density is not finite",
         "density left its allowed range")


class StateCheck(Tool):
    """Stop the run within one step on NaN/Inf in r, u, rho or a density outside
    [rho_min, rho_max] x rho0; saves the last good state (start of the step) next to the
    outputs as ``last_good_state.h5`` and exits with status 3."""

    name = "check.state"
    reads_all = True  # saves the whole last good state when it stops the run
    #: checks its own rows on every rank; the first bad particle of any rank stops all
    reduces_across_ranks = True
    #: ... and only then: for the skipping of unused terms it reads what it declares (the
    #: saved file may then hold a skipped term's value of an earlier evaluation)
    reads_all_on_failure_only = True
    reads = LAST_GOOD + ("rho0",)
    rho_min = Param(float, 0.5, doc="smallest allowed rho / rho0", check=positive)
    rho_max = Param(float, 2.0, doc="largest allowed rho / rho0", check=positive)

    def validate(self):
        if self.rho_min >= 1.0 or self.rho_max <= 1.0:
            raise ValueError("expected rho_min < 1 < rho_max (ratios to rho0)")

    def run(self, a):
        rho0 = a["rho0"]
        i, code = first_bad(a["r"], a["u"], a["rho"], rho0 * self.rho_min, rho0 * self.rho_max)
        found = None
        if i >= 0:  # the bad particle of lowest id, so any particle order names the same
            i = self._lowest_bad(a, rho0)
            code = first_bad(a["r"][i:i + 1], a["u"][i:i + 1], a["rho"][i:i + 1],
                             rho0 * self.rho_min, rho0 * self.rho_max)[1]
            value = {0: a["r"][i], 1: a["u"][i], 2: a["rho"][i], 3: a["rho"][i]}[code]
            found = (int(a["id"][i]), int(code), np.asarray(value))
        bad = [f for f in a.comm.allgather(found) if f is not None]
        if not bad:
            return
        pid, code, value = min(bad, key=lambda f: f[0])
        saved = self._save_last_good(a)
        raise SimulationDiverged(
            f"the simulation diverged at step {a['step']}, t = {a['t']:.6g} s: particle {pid} "
            f"{_WHAT[code]} ({np.array2string(np.asarray(value), precision=6)}; allowed density "
            f"{rho0 * self.rho_min:g}..{rho0 * self.rho_max:g}). {saved}")

    def _lowest_bad(self, a, rho0) -> int:
        """Row of the lowest-id particle that fails the check (run only on a failure)."""
        r, u, rho = (np.asarray(a[k], dtype=np.float64) for k in ("r", "u", "rho"))
        with np.errstate(invalid="ignore"):
            bad = (~np.isfinite(r).all(axis=1) | ~np.isfinite(u).all(axis=1)
                   | ~np.isfinite(rho) | (rho < rho0 * self.rho_min)
                   | (rho > rho0 * self.rho_max))
        rows = np.flatnonzero(bad)
        return int(rows[np.argmin(a["id"][rows])])

    def _save_last_good(self, a) -> str:
        return save_last_good_state(self.context, a)


def save_last_good_state(context, a) -> str:
    """Save the start of the failed step (r_n, u_n, rho_n) as ``last_good_state.h5``."""
    out = context.out_dir if context is not None else None
    if out is None:
        return "No output directory: nothing saved."
    from ..engine.runner import gather_state
    from ..engine.state import State
    from ..io.checkpoint import save_checkpoint

    local = a.snapshot()
    st = State(ndim=local.ndim, real=local.real, n=local.n, box=local.box)
    st.fields = dict(local.fields)
    st.fields["r"], st.fields["u"], st.fields["rho"] = a["r_n"], a["u_n"], a["rho_n"]
    st.fields["rho_dev"] = a["rho_dev_n"]
    st.scalars = dict(local.scalars)
    st.scalars["t"] = a["t"] - a["dt"]
    st.scalars["step"] = a["step"] - 1
    path = out / "last_good_state.h5"
    good = gather_state(st, a.comm)  # a distributed run: every rank's rows, on rank 0
    if good is None:
        return f"Last good state (step {a['step'] - 1}) saved to {path}."
    save_checkpoint(path, good, getattr(context, "provenance_toml", ""))
    return f"Last good state (step {a['step'] - 1}) saved to {path}."


class EnergyCheck(Tool):
    """Stop the run as diverged when the total energy has changed by more than
    ``max_change`` x E_k(0) (|dE_total*|): an explicit scheme pumping energy is unstable, even
    while every field is still finite."""

    name = "check.energy"
    reads_all = True  # saves the whole last good state when it stops the run
    reduces_across_ranks = True  # dE_total_star is global; the fastest particle too
    reads = (Scalar("dE_total_star", units="1"),) + LAST_GOOD
    max_change = Param(float, 1.0, doc="largest allowed |E_total - E_total(0)| / E_k(0)",
                       check=positive)

    def run(self, a):
        change = a["dE_total_star"]
        if abs(change) <= self.max_change:
            return
        speed = np.linalg.norm(np.asarray(a["u"], dtype=np.float64), axis=1)
        fastest = (-1.0, 0)  # (speed, -id): ties go to the lowest id, in any particle order
        if np.isfinite(speed).any():
            top = np.nanmax(speed)
            fastest = (float(top), -int(np.min(a["id"][speed == top])))
        top_speed, top_id = max(a.comm.allgather(fastest))
        top_id = -top_id
        saved = save_last_good_state(self.context, a)
        raise SimulationDiverged(
            f"the simulation is unstable at step {a['step']}, t = {a['t']:.6g} s: the total "
            f"energy changed by {change:.3g} E_k(0), more than max_change = {self.max_change:g} "
            f"(parameter max_energy_change); fastest particle {top_id} at "
            f"|u| = {top_speed:.4g} m/s. {saved}")
