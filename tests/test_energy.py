"""Energy analysis (spec Secs. 3-4): what ``analysis.*`` books and what the writers record.

* a lattice at rest books exactly zero for every power and residual (tool level and a whole
  pipeline started from a hand-made state);
* P_k^{n*} is (E_k^{n+1} - E_k^n)/dt to round-off for Euler, Heun and the implicit midpoint;
* the discrete balance (Eq. 38) closes to round-off, also with viscosity (Taylor-Green);
* R_Dt of the implicit midpoint falls with the inner tolerance, explicit Euler's does not;
* E_mu grows and makes E_total far more constant than E_k + E_c (Taylor-Green);
* e_gradgamma is written, zero at t = 0, non-zero at the truncated free surface later;
* series.nc / particles.nc hold the documented variables with units, long names and the
  resolved pipeline, and survive SIGKILL with every completed record.

Sizes are tiny (jets nx = 16, Taylor-Green nx = 24, a few steps) and every run reuses the
shipped pipelines, so only two fused loops compile (inviscid and viscous).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
import xarray as xr
from conftest import PIPELINES, ROOT, load_nc

from pipesph.api import load, run
from pipesph.cases.base import lattice
from pipesph.engine.runner import run_pipeline
from pipesph.engine.state import Box
from pipesph.testing import context, interactions, make_state, rates_state, run_tool

SCHEMES = ("euler", "heun", "implicit_midpoint")
JETS = {"nx": 16, "t_end": 0.005}            # Co = 0.5: dt = 6.25e-4, 8 steps
TGV = {"nx": 24, "h_over_dx": 2.0, "t_end": 0.06}   # dt = 2.6e-3, 23 steps, nu = 2 pi / 1000
#: every power, residual and energy the analysis books (all must vanish at rest)
BOOKED = ("P_k", "P_c", "P_g", "P_mu", "P_gradgamma", "P_k_nstar", "P_c_nstar", "P_Du_Dt",
          "P_Drho_Dt", "P_Dt", "P_c_quad", "balance_error", "R_dt", "R_gradgamma", "R_dt_star",
          "R_gradgamma_star", "E_mu", "E_k", "E_p", "E_c", "E_total", "dE_total_star",
          "dE_k_star")
SERIES_VARIABLES = ("time", "step", "dt", "n_evals", "E_k", "E_p", "E_c", "E_mu", "E_total", "P_k",
                    "P_c", "P_g", "P_mu", "P_gradgamma", "P_k_nstar", "P_c_nstar", "P_Dt",
                    "P_c_quad", "R_dt", "R_gradgamma", "dE_total_star", "dE_k_star",
                    "R_dt_star", "R_gradgamma_star")
PARTICLE_VARIABLES = ("x", "y", "u", "v", "rho", "p", "m", "e_gradgamma", "id", "kind", "step")


pytestmark = pytest.mark.usefixtures("one_numba_thread")


@pytest.fixture(scope="module")
def jets(tmp_path_factory):
    """The jets case with each scheme: scheme -> (run result, series, particles)."""
    out = {}
    for scheme in SCHEMES:
        d = tmp_path_factory.mktemp(scheme)
        res = run(PIPELINES / f"{scheme}.toml", JETS, out_dir=d, quiet=True)
        out[scheme] = (res, load_nc(d / "series.nc"), load_nc(d / "particles.nc"))
    return out


@pytest.fixture(scope="module")
def tgv(tmp_path_factory):
    """Viscous Taylor-Green vortex, implicit midpoint (bell, M = 10)."""
    d = tmp_path_factory.mktemp("tgv")
    res = run(PIPELINES / "tgv_implicit_midpoint.toml", TGV, out_dir=d, quiet=True)
    return res, load_nc(d / "series.nc")


def steps(series, name):
    """Values of one series variable for the steps (record 0 is the initial state)."""
    return np.asarray(series[name].values[1:], dtype=float)


def balance_scale(series, k=2.0):
    """Magnitude of the terms of Eq. 38, per step."""
    terms = [steps(series, n) for n in ("P_k_nstar", "P_g", "P_c_nstar", "P_mu", "P_Dt")]
    terms.append((k - 2.0) * steps(series, "P_gradgamma"))
    return np.sum(np.abs(terms), axis=0)


# ------------------------------------------------------------------ 1. a lattice at rest

def _rest_step(periodic: bool, p0: float, nx: int = 12, rho0: float = 1.0, c0: float = 10.0):
    """One Euler step and its a-posteriori analysis, tool by tool, on a lattice at rest."""
    dx = 1.0 / nx
    r = lattice((nx, nx), dx, (0.0, 0.0))
    n = len(r)
    box = Box(np.zeros(2), np.ones(2), np.full(2, periodic))
    st = rates_state(r, np.zeros((n, 2)), np.full(n, rho0), np.full(n, rho0 * dx * dx), box,
                     h=2 * dx)
    st.scalars.update(dt=0.5 * dx / c0, t=0.0, step=0, dx=dx)
    ctx = context()
    eos = {"c0": c0, "p0": p0}
    terms = ["term.shepard_gradient", "term.velocity_divergence", "term.pressure_gradient"]

    def rates():
        run_tool("eos.linear", st, ctx, **eos)
        interactions(st, terms)
        run_tool("sph.rates", st, ctx, k=2.0, nu=0.0)

    run_tool("analysis.energies", st, ctx, **eos)
    run_tool("scheme.store_start", st, ctx)
    rates()
    run_tool("euler.increments", st, ctx)
    run_tool("scheme.update", st, ctx)
    st.scalars["t"] += st.scalars["dt"]
    st.scalars["step"] += 1
    live = {k: st.fields[k].copy() for k in ("r", "u", "rho", "rho_dev", "id")}
    run_tool("analysis.extend_midpoint", st, ctx)
    rates()
    run_tool("analysis.balance", st, ctx, k=2.0, nu=0.0, **eos)
    # what state.on_copy does: the live state is back at t_{n+1}, in its own particle order
    order = np.argsort(st.fields["id"])[np.argsort(np.argsort(live["id"]))]
    st.reorder(order)
    for name in ("r", "u", "rho", "rho_dev"):
        st.fields[name] = live[name]
    run_tool("eos.linear", st, ctx, **eos)
    run_tool("analysis.energies", st, ctx, **eos)
    return st


@pytest.mark.parametrize("periodic", [True, False], ids=["periodic", "free_surface"])
def test_rest_lattice_books_exact_zero(periodic):
    """u = 0, rho = rho0, p0 = 0: p = 0 everywhere, so every term is exactly 0, also at a
    truncated free surface where grad(gamma) is O(1/dx)."""
    st = _rest_step(periodic, p0=0.0)
    s = st.scalars
    assert {k: s[k] for k in BOOKED if s[k] != 0.0} == {}
    assert not np.any(st.fields["e_gradgamma"])
    assert not np.any(st.fields["u"]) and np.all(st.fields["rho"] == 1.0)
    if not periodic:  # the zero is not because grad(gamma) vanished
        assert np.abs(st.fields["grad_gamma"]).max() > 1.0


def test_rest_periodic_lattice_with_background_pressure_is_round_off():
    """Uniform p = p0 = 3 on a periodic lattice: grad p = 0 exactly, grad(gamma) = 0 up to
    round-off, so every power is round-off of the scale p0 c0 |Omega| / dx."""
    st = _rest_step(True, p0=3.0)
    scale = 3.0 * 10.0 * 1.0 / (1.0 / 12)
    s = st.scalars
    worst = max(abs(s[k]) for k in BOOKED if k.startswith(("P_", "R_", "balance")))
    assert worst < 1e-12 * scale
    assert np.abs(st.fields["grad_gamma"]).max() < 1e-12 * 12


def _rest_state(n_side, dx, lo, periodic):
    r = lattice((n_side, n_side), dx, tuple(lo))
    n = len(r)
    z = np.zeros((n, 2))
    box = Box(np.asarray(lo, float), np.asarray(lo, float) + n_side * dx, np.full(2, periodic))
    return make_state(2, "float64", box=box, scalars={"dx": dx, "t": 0.0, "step": 0}, r=r, u=z,
                      rho=np.ones(n), m=np.full(n, dx * dx), id=np.arange(n), Dr_Dt=z,
                      Du_Dt=z, Drho_Dt=np.zeros(n))


@pytest.mark.parametrize("pipeline, overrides, periodic", [
    ("implicit_midpoint.toml", {"t_end": 0.0025}, False),
    ("tgv_implicit_midpoint.toml", {**TGV, "t_end": 0.01, "p0": 0.0}, True),
], ids=["jets", "tgv_viscous"])
def test_rest_whole_pipeline_series_is_zero(tmp_path, pipeline, overrides, periodic):
    """The shipped pipeline (midpoint iterations, analysis, writers) started from a lattice at
    rest, handed to the runner as a checkpointed state: every booked term is 0 every step."""
    pipe = load(PIPELINES / pipeline, overrides, out_dir=tmp_path)
    if periodic:
        L = 2 * np.pi
        st = _rest_state(TGV["nx"], L / TGV["nx"], (0.0, 0.0), True)
    else:
        st = _rest_state(16, 2.0 / 16, (-1.0, -1.0), False)
    state, _ = run_pipeline(pipe, st, resume=True)
    assert state.scalars["step"] >= 4
    series = load_nc(tmp_path / "series.nc")
    assert len(series.time) == state.scalars["step"] + 1
    for name in BOOKED:
        values = steps(series, name)
        assert np.all(values == 0.0), (name, values)
    e = load_nc(tmp_path / "particles.nc").e_gradgamma.values[-1]
    assert np.all(e == 0.0)


# ------------------------------------------------------------------ 2. P_k^{n*} is exact

@pytest.mark.parametrize("scheme", SCHEMES)
def test_discrete_kinetic_power_is_exact(jets, scheme):
    _, s, _ = jets[scheme]
    e_k = s.E_k.values
    direct = np.diff(e_k) / steps(s, "dt")
    booked = steps(s, "P_k_nstar")
    scale = np.abs(booked).max()
    assert len(booked) == 8 and scale > 10.0  # E_k falls by tens of W at impact
    np.testing.assert_allclose(booked, direct, rtol=0, atol=1e-10 * scale)


# ------------------------------------------------------------------ 3. Eq. 38 closes

def _check_balance(s, k=2.0):
    scale = balance_scale(s, k)
    err = steps(s, "balance_error")
    assert np.all(np.abs(err) <= 1e-10 * scale), np.abs(err) / scale
    # the recorded residual is the one of the recorded terms
    recomputed = (steps(s, "P_k_nstar") + steps(s, "P_g") + steps(s, "P_c_nstar")
                  - steps(s, "P_mu") - steps(s, "P_Dt") - (k - 2.0) * steps(s, "P_gradgamma"))
    np.testing.assert_allclose(err, recomputed, rtol=0, atol=1e-12 * scale.max())
    # semi-discrete identity (Eq. 20) at t*: P_k + P_g + P_c = P_mu + (k - 2) P_gradgamma
    inst = (steps(s, "P_k") + steps(s, "P_g") + steps(s, "P_c") - steps(s, "P_mu")
            - (k - 2.0) * steps(s, "P_gradgamma"))
    assert np.all(np.abs(inst) <= 1e-10 * scale)
    # P_c_quad closes the gap between P_c^{n*} and the directly computed E_c change
    dec = np.diff(s.E_c.values) / steps(s, "dt")
    np.testing.assert_allclose(steps(s, "P_c_nstar") + steps(s, "P_c_quad"), dec, rtol=0,
                               atol=1e-10 * scale.max())
    return scale


@pytest.mark.parametrize("scheme", SCHEMES)
def test_discrete_balance_closes_each_step(jets, scheme):
    _, s, _ = jets[scheme]
    _check_balance(s)
    if scheme == "euler":  # the balance is not trivially closed by P_Dt = 0
        assert np.all(np.abs(steps(s, "P_Dt")) > 1e-3 * balance_scale(s))


def test_discrete_balance_closes_viscous_taylor_green(tgv):
    _, s = tgv
    scale = _check_balance(s)
    p_mu = steps(s, "P_mu")
    assert np.all(p_mu < 0) and np.all(np.abs(p_mu) > 0.1 * scale)


# ------------------------------------------------------------------ 4. R_Dt vs tolerance

def test_midpoint_residual_vanishes_with_inner_tolerance(jets, tmp_path):
    cap = 200
    worst, evals = {}, {}
    for tol in (1e-3, 1e-6, 1e-9):
        d = tmp_path / f"tol{tol:g}"
        run(PIPELINES / "implicit_midpoint.toml",
            {**JETS, "solver": "constant", "relaxation": 1.0, "tolerance": tol,
             "iterations": cap}, out_dir=d, quiet=True)
        s = load_nc(d / "series.nc")
        worst[tol] = steps(s, "R_dt_star").max()
        evals[tol] = steps(s, "n_evals").max()
    # measured at nx = 16, Co = 0.5: 1.9e-4, 7.7e-8, 8.2e-10
    assert worst[1e-3] > 10 * worst[1e-6] > 100 * worst[1e-9]
    assert worst[1e-9] < 1e-8
    assert evals[1e-3] < evals[1e-6] < evals[1e-9] < cap  # the tolerance ended the loop
    # explicit Euler at the same Co: R_Dt* = 0.25 .. 0.44, never close to zero
    euler = steps(jets["euler"][1], "R_dt_star")
    assert euler.min() > 0.05
    assert euler.min() > 100 * worst[1e-3]


# ------------------------------------------------------------------ 5. dissipated energy

def test_dissipated_energy_grows_and_closes_total(tgv):
    _, s = tgv
    e_mu = s.E_mu.values
    assert e_mu[0] == 0.0 and np.all(np.diff(e_mu) > 0.0)
    np.testing.assert_allclose(np.diff(e_mu), -steps(s, "P_mu") * steps(s, "dt"), rtol=1e-12)
    total = s.E_total.values
    np.testing.assert_allclose(total, s.E_k + s.E_p + s.E_c + s.E_mu, rtol=1e-14)
    mech = s.E_k.values + s.E_c.values
    drift_mech = np.abs(mech - mech[0]).max()      # 1.4e-2 J: the dissipated energy
    drift_total = np.abs(total - total[0]).max()   # 4e-8 J
    assert drift_mech > 0.5 * e_mu[-1]
    assert drift_total < 1e-3 * drift_mech


# ------------------------------------------------------------------ 6. e_gradgamma

def test_e_gradgamma_at_free_surface(jets):
    res, _, p = jets["implicit_midpoint"]
    assert "e_gradgamma" in p.data_vars
    assert p.sizes["time"] >= 2 and p.time.values[-1] == pytest.approx(JETS["t_end"])
    dx = 2.0 / JETS["nx"]
    x0, y0 = p.x.values[0], p.y.values[0]
    depth = np.minimum(1.0 - np.abs(x0), 1.0 - np.abs(y0))  # to the free sides and ends
    surface = depth < dx
    interior = depth > 4 * dx  # beyond the support 2h = 4 dx
    e = p.e_gradgamma.values[-1]
    assert np.all(np.isfinite(e))
    assert np.count_nonzero(np.abs(e[surface]) > 1e-12) >= 0.9 * surface.sum()
    assert np.abs(e[surface]).max() > 10 * np.abs(e[interior]).max()  # 0.77 vs 0.011
    # written in the original particle order: the final state, sorted back by id
    order = np.argsort(res.state.fields["id"], kind="stable")
    np.testing.assert_array_equal(e, res.state.fields["e_gradgamma"][order])


def test_e_gradgamma_zero_at_t0(jets):
    _, _, p = jets["implicit_midpoint"]
    assert p.time.values[0] == 0.0
    np.testing.assert_array_equal(p.e_gradgamma.values[0], 0.0)


# ------------------------------------------------------------------ 7. documented outputs

@pytest.mark.parametrize("scheme", SCHEMES)
def test_outputs_document_their_variables(jets, scheme):
    res, s, p = jets[scheme]
    resolved = (res.out_dir / "pipeline.resolved.toml").read_text()
    for ds, names in ((s, SERIES_VARIABLES), (p, PARTICLE_VARIABLES)):
        missing = [n for n in names if n not in ds.variables]
        assert not missing
        for n in names:
            attrs = ds[n].attrs
            assert isinstance(attrs.get("units"), str) and attrs["units"], n
            assert isinstance(attrs.get("long_name"), str) and attrs["long_name"], n
        assert ds.attrs["pipeline"] == resolved
        doc = tomllib.loads(ds.attrs["pipeline"])
        assert doc["pipeline"]["name"] == scheme
        assert doc["parameters"]["nx"] == JETS["nx"]
        assert doc["parameters"]["t_end"] == JETS["t_end"]
    assert s["E_k"].attrs["units"] == "J" and s["P_k"].attrs["units"] == "W"
    assert s["R_dt_star"].attrs["units"] == "1" and p["e_gradgamma"].attrs["units"] == "J kg-1"
    assert np.all(np.diff(s.step.values) == 1) and s.step.values[0] == 0
    np.testing.assert_array_equal(steps(s, "n_evals"), {"euler": 1, "heun": 2,
                                                        "implicit_midpoint": 10}[scheme])
    assert p.sizes["particle"] == JETS["nx"] ** 2  # two jets of nx x nx/2


# ------------------------------------------------------------------ 8. SIGKILL mid-way

def _records(path):
    """Records of a file being written, or None while it cannot be read yet."""
    try:
        with xr.open_dataset(path, cache=False) as ds:
            return ds.load()
    except (OSError, ValueError, KeyError, RuntimeError):
        return None


def test_sigkill_leaves_readable_files(tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "pipesph.cli", "run", "pipelines/implicit_midpoint.toml",
           "--set", "nx=16", "--set", "t_end=1.0", "--set", "output_every=2",
           "--out", str(out), "--quiet"]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    seen = None
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and proc.poll() is None:
            seen = _records(out / "series.nc") if (out / "series.nc").exists() else None
            if seen is not None and seen.sizes["time"] >= 6:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert seen is not None and seen.sizes["time"] >= 6, "no records within the deadline"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL  # killed, not finished

    series = load_nc(out / "series.nc")
    t = series.time.values
    assert len(t) >= seen.sizes["time"] and len(t) < 1600
    assert np.all(np.diff(t) > 0) and t[0] == 0.0
    assert not np.any(np.isnan(series.E_k.values))
    assert not np.any(np.isnan(steps(series, "R_dt")))
    # every record seen while running is still there, unchanged
    n = seen.sizes["time"]
    np.testing.assert_array_equal(series.E_k.values[:n], seen.E_k.values)
    np.testing.assert_array_equal(t[:n], seen.time.values)

    particles = load_nc(out / "particles.nc")
    tp = particles.time.values
    assert len(tp) >= 2 and np.all(np.diff(tp) > 0) and tp[0] == 0.0
    assert np.all(np.isin(tp, t))
    for name in ("x", "y", "u", "v", "rho", "p", "m"):
        assert not np.any(np.isnan(particles[name].values)), name
