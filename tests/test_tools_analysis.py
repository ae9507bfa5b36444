"""Unit tests of the energy analysis tools and the safety checks, each run ALONE on hand-made
states through ``pipesph.testing``: energies and powers against their defining sums, the
extended-midpoint move and its restore, and the divergence checks (a good state passes, a bad
one raises ``SimulationDiverged`` and saves the last good state).
"""
from __future__ import annotations

import numpy as np
import pytest

from pipesph import Box, Field, Scalar, SimulationDiverged, Tool
from pipesph.io.checkpoint import load_checkpoint
from pipesph.testing import context, interactions, make_state, make_tool, rates_state, run_tool

tool = pytest.mark.tool
N, D = 30, 2


def rng(seed):
    return np.random.default_rng(seed)


def energy_of(rho, rho0, c0, p0):
    """e(rho) of the linear EOS: de/drho = p / rho^2, e(rho0) = 0."""
    return c0**2 * (np.log(rho / rho0) + rho0 / rho - 1.0) + p0 * (1.0 / rho0 - 1.0 / rho)


# ----------------------------------------------------------------------------------------
# analysis.energies
# ----------------------------------------------------------------------------------------
@tool("analysis.energies")
def test_energies_are_their_sums():
    g = rng(1)
    rho0, c0, p0, grav = 1.2, 15.0, 3.0, [0.5, -9.81]
    m, u, r = g.uniform(0.5, 1.5, N), g.normal(size=(N, D)), g.uniform(-1, 1, (N, D))
    rho = rho0 * (1 + g.uniform(-0.1, 0.1, N))
    st = make_state(m=m, u=u, r=r, rho=rho, scalars={"rho0": rho0})
    tool_ = make_tool("analysis.energies", c0=c0, p0=p0, gravity=grav)
    run_tool(tool_, st)
    s = st.scalars
    e_k = 0.5 * np.sum(m * np.sum(u * u, axis=1))
    e_p = -np.sum(m * (r @ np.array(grav)))
    e_c = np.sum(m * energy_of(rho, rho0, c0, p0))
    assert s["E_k"] == pytest.approx(e_k, rel=1e-14)
    assert s["E_p"] == pytest.approx(e_p, rel=1e-13)
    assert s["E_c"] == pytest.approx(e_c, rel=1e-11)
    assert s["E_total"] == pytest.approx(e_k + e_p + e_c, rel=1e-13)
    assert s["E_k0"] == s["E_k"] and s["E_total0"] == s["E_total"]
    assert s["dE_total_star"] == 0.0 and s["dE_k_star"] == 0.0
    # a later call: relative changes against the first one, E_k(0) as the scale
    st.fields["u"] *= 2.0
    run_tool(tool_, st)
    assert s["E_k0"] == pytest.approx(e_k, rel=1e-14)
    assert s["E_k"] == pytest.approx(4 * e_k, rel=1e-14)
    assert s["dE_k_star"] == pytest.approx(3.0, rel=1e-13)
    assert s["dE_total_star"] == pytest.approx(3.0, rel=1e-12)


@tool("analysis.energies")
def test_energies_rest_state_and_dissipation():
    """At rest E_k = 0 (the reference then is 1 J); with ``dissipation`` E_mu is added."""
    st = make_state(m=np.ones(N), u=np.zeros((N, D)), rho=np.ones(N),
                    scalars={"E_mu": 0.25})
    run_tool("analysis.energies", st, c0=10.0, dissipation=True)
    s = st.scalars
    assert s["E_k"] == 0.0 and s["E_c"] == 0.0 and s["E_p"] == 0.0
    assert s["E_total"] == 0.25


@tool("analysis.energies")
def test_compressibility_energy_is_exact_for_tiny_deviations_in_float32():
    """e = c0^2 (ln(1 + z) - z / (1 + z)) = c0^2 z^2 / 2 + O(z^3), z = rho_dev / rho0: taken
    from rho_dev, E_c keeps its precision where rho itself cannot resolve the deviation."""
    dev = np.full(N, 1e-6)
    st = make_state(precision="float32", m=np.ones(N), u=np.zeros((N, D)), rho=1.0 + dev,
                    rho_dev=dev)
    run_tool("analysis.energies", st, c0=100.0)
    assert st.scalars["E_c"] == pytest.approx(N * 1e4 * 1e-12 / 2, rel=1e-5)


# ----------------------------------------------------------------------------------------
# analysis.extend_midpoint / state.on_copy
# ----------------------------------------------------------------------------------------
def step_state(seed):
    """A state after a step: f^n, increments, and f^{n+1} = f^n + dt Df/Dt."""
    g = rng(seed)
    rho0, dt = 1.1, 2e-3
    r_n, u_n, dev_n = g.uniform(size=(N, D)), g.normal(size=(N, D)), g.uniform(-.01, .01, N)
    Dr, Du, Drho = g.normal(size=(N, D)), g.normal(size=(N, D)), g.normal(size=N)
    return make_state(r_n=r_n, u_n=u_n, rho_dev_n=dev_n, Dr_Dt=Dr, Du_Dt=Du, Drho_Dt=Drho,
                      r=r_n + dt * Dr, u=u_n + dt * Du, rho_dev=dev_n + dt * Drho,
                      rho=rho0 + dev_n + dt * Drho, scalars={"rho0": rho0, "dt": dt})


@tool("analysis.extend_midpoint")
def test_extend_midpoint_moves_half_a_step_and_keeps_the_end_state():
    st = step_state(2)
    f = {k: v.copy() for k, v in st.fields.items()}
    half = 0.5 * st.scalars["dt"]
    run_tool("analysis.extend_midpoint", st)
    assert np.array_equal(st.fields["rho_dev_new"], f["rho_dev"])
    np.testing.assert_allclose(st.fields["r"], f["r_n"] + half * f["Dr_Dt"], rtol=1e-14)
    np.testing.assert_allclose(st.fields["u"], f["u_n"] + half * f["Du_Dt"], rtol=1e-14)
    np.testing.assert_allclose(st.fields["rho_dev"], f["rho_dev_n"] + half * f["Drho_Dt"],
                               rtol=1e-13)
    assert np.array_equal(st.fields["rho"], st.scalars["rho0"] + st.fields["rho_dev"])
    # the extended midpoint is the mean of the two ends
    np.testing.assert_allclose(st.fields["u"], 0.5 * (f["u_n"] + f["u"]), rtol=1e-13,
                               atol=1e-15)


class _Shuffle(Tool):
    """Reverses the particle order (as a neighbour search may), writes id-tagged data."""

    name = "test.shuffle"
    reorders_particles = True
    reads = ("id",)
    writes = (Field("tag", units="1"), Scalar("tag_sum", units="1"))

    def run(self, a):
        a.reorder(np.arange(a.n)[::-1])
        a["tag"] = 2.0 * a["id"]
        a["tag_sum"] = float(np.sum(a["tag"]))


@tool("state.on_copy", "analysis.extend_midpoint")
def test_on_copy_runs_its_body_on_a_copy_and_keeps_scalars_and_listed_fields():
    """The live state never moves nor reorders; written scalars and `keep` fields come back,
    aligned by particle id."""
    st = step_state(3)
    st.fields["id"] = np.arange(N)[::-1].copy()  # a live order that is not the identity
    end = {k: st.fields[k].copy() for k in ("r", "u", "rho", "rho_dev", "id")}
    ctx = context()
    body = [make_tool("analysis.extend_midpoint", ctx, id="extend"),
            make_tool(_Shuffle, ctx, id="shuffle")]
    block = make_tool("state.on_copy", ctx, body=body, keep=["tag"])
    run_tool(block, st, ctx)
    for name, value in end.items():
        assert np.array_equal(st.fields[name], value), name
    np.testing.assert_array_equal(st.fields["tag"], 2.0 * st.fields["id"])
    assert st.scalars["tag_sum"] == 2.0 * sum(range(N))
    assert "rho_dev_new" not in st.fields  # not kept


# ----------------------------------------------------------------------------------------
# analysis.balance
# ----------------------------------------------------------------------------------------
def balance_state(seed, ndim=D):
    g = rng(seed)
    rho0, dt = 1.0, 1e-3
    dev_n, dev_new = g.uniform(-.02, .02, N), g.uniform(-.02, .02, N)
    dev = 0.5 * (dev_n + dev_new)
    return make_state(
        ndim=ndim, m=g.uniform(.5, 1.5, N), u=g.normal(size=(N, ndim)), rho=rho0 + dev,
        rho_dev=dev, p=g.uniform(-1, 2, N), du_dt=g.normal(size=(N, ndim)),
        drho_dt=g.normal(size=N), grad_gamma=g.normal(size=(N, ndim)),
        lap_u=g.normal(size=(N, ndim)), Du_Dt=g.normal(size=(N, ndim)),
        Drho_Dt=g.normal(size=N), u_n=g.normal(size=(N, ndim)), rho_dev_n=dev_n,
        rho_dev_new=dev_new, e_gradgamma=g.normal(size=N), r_n=g.normal(size=(N, ndim)),
        Dr_Dt=g.normal(size=(N, ndim)), scalars={"rho0": rho0, "dt": dt, "t": 0.5, "E_mu": 0.125})


@tool("analysis.balance")
def test_balance_books_every_term():
    k, nu, rho0, c0, p0, grav, length = 1.0, 0.01, 1.0, 20.0, 0.5, [0.3, -2.0], 2.0
    st = balance_state(4)
    f = {k_: v.copy() for k_, v in st.fields.items()}
    s0 = dict(st.scalars)
    bal = make_tool("analysis.balance", k=k, nu=nu, c0=c0, p0=p0, gravity=grav,
                    length=length)
    run_tool(bal, st)
    m, u, rho, p = f["m"], f["u"], f["rho"], f["p"]

    def dot(a, b):
        return np.einsum("ia,ia->i", a, b)

    w, vol, dt = p / rho**2, m / rho, s0["dt"]
    pk, pc = np.sum(m * dot(u, f["du_dt"])), np.sum(m * w * f["drho_dt"])
    pg = -np.sum(m * (u @ np.array(grav)))
    pmu = np.sum(vol * nu * rho0 * dot(u, f["lap_u"]))
    pgg = -np.sum(vol * p * dot(u, f["grad_gamma"]))
    pkn, pcn = np.sum(m * dot(u, f["Du_Dt"])), np.sum(m * w * f["Drho_Dt"])

    def e_c(dev):
        return np.sum(m * energy_of(rho0 + dev, rho0, c0, p0))

    ek0 = 0.5 * np.sum(m * dot(f["u_n"], f["u_n"]))  # booked from u_n when absent
    rdt = np.sum(np.abs(m * dot(u, f["Du_Dt"] - f["du_dt"]))
                 + np.abs(m * w * (f["Drho_Dt"] - f["drho_dt"])))
    rgg = np.sum(np.abs(vol * p * dot(u, f["grad_gamma"])))
    expected = {
        "P_k": pk, "P_c": pc, "P_g": pg, "P_mu": pmu, "P_gradgamma": pgg,
        "P_k_nstar": pkn, "P_c_nstar": pcn, "P_Du_Dt": pkn - pk, "P_Drho_Dt": pcn - pc,
        "P_Dt": pkn - pk + pcn - pc,
        "P_c_quad": (e_c(f["rho_dev_new"]) - e_c(f["rho_dev_n"])) / dt - pcn,
        "balance_error": pk + pg + pc - pmu - (k - 2) * pgg,  # P_Dt cancels the n* parts
        "R_dt": rdt, "R_gradgamma": rgg, "E_k0": ek0,
        "R_dt_star": rdt * length / (c0 * ek0), "R_gradgamma_star": rgg * length / (c0 * ek0),
        "E_mu": s0["E_mu"] - pmu * dt, "t_mid": s0["t"] - 0.5 * dt,
        # constant g: (E_g^{n+1} - E_g^n)/dt - P_g = -sum m g . (Dr/Dt - u*)
        "P_g_pos": -np.sum(m * ((f["Dr_Dt"] - u) @ np.array(grav))),
    }
    for name, value in expected.items():
        assert st.scalars[name] == pytest.approx(value, rel=1e-10, abs=1e-12), name
    assert st.scalars["analysis_evaluations"] == 1
    np.testing.assert_allclose(st.fields["e_gradgamma"],
                               f["e_gradgamma"] + dt * p / rho * dot(u, f["grad_gamma"]),
                               rtol=1e-13, atol=1e-15)


@tool("analysis.balance", "sph.interactions", "term.shepard_gradient",
      "term.velocity_divergence", "term.pressure_gradient", "sph.rates", "eos.linear")
@pytest.mark.parametrize("k", [2.0, 0.0])
def test_balance_of_exact_sph_rates_closes_to_round_off(k):
    """With du/dt, drho/dt from the SPH operators on a random periodic set (no gravity, no
    viscosity) P_k + P_c = (k - 2) P_gradgamma identically (skew-adjointness), so the
    booked balance error is round-off."""
    g = rng(5)
    n, c0 = 300, 10.0
    r = g.uniform(size=(n, D))
    box = Box(np.zeros(2), np.ones(2), np.ones(2, bool))
    rho = 1.0 + g.uniform(-0.02, 0.02, n)
    st = rates_state(r, g.normal(size=(n, D)), rho, rho / n, box, h=0.08)
    run_tool("eos.linear", st, c0=c0, p0=2.0)
    interactions(st, ["term.shepard", "term.shepard_gradient", "term.velocity_divergence",
                      "term.pressure_gradient", ("term.viscosity_morris", {"eta2": 0.01})])
    run_tool("sph.rates", st, k=k)
    f = st.fields
    f["Du_Dt"], f["Drho_Dt"] = f["du_dt"].copy(), f["drho_dt"].copy()
    f["u_n"], f["rho_dev_n"], f["rho_dev_new"] = f["u"].copy(), f["rho_dev"], f["rho_dev"]
    st.scalars.update(dt=1e-3, t=1e-3)
    run_tool("analysis.balance", st, k=k, c0=c0, p0=2.0)
    s = st.scalars
    scale = abs(s["P_k"]) + abs(s["P_c"]) + abs(s["P_gradgamma"])
    assert scale > 0
    assert abs(s["balance_error"]) < 1e-12 * scale
    assert s["P_Dt"] == 0.0 and s["R_dt"] == 0.0  # increments equal the rates


# ----------------------------------------------------------------------------------------
# check.state / check.energy
# ----------------------------------------------------------------------------------------
def checked_state(seed=6):
    g = rng(seed)
    r, u, rho = g.uniform(size=(N, D)), g.normal(size=(N, D)), 1.0 + g.uniform(-.1, .1, N)
    return make_state(r=r, u=u, rho=rho, m=np.ones(N), id=g.permutation(N),
                      r_n=r - 0.01, u_n=u * 0.5, rho_n=rho.copy(), rho_dev_n=rho - 1.0,
                      scalars={"t": 0.3, "dt": 0.1, "step": 3, "rho0": 1.0,
                               "dE_total_star": 0.0})


@tool("check.state")
def test_state_check_passes_a_good_state():
    st = checked_state()
    before = {k: v.copy() for k, v in st.fields.items()}
    run_tool("check.state", st, rho_min=0.8, rho_max=1.2)
    for k, v in before.items():
        assert np.array_equal(st.fields[k], v)


@tool("check.state")
@pytest.mark.parametrize("field, index, value, what", [
    ("u", 4, np.nan, "velocity is not finite"), ("r", 7, np.inf, "position is not finite"),
    ("rho", 2, np.nan, "density is not finite"), ("rho", 9, 1.5, "density left its allowed")])
def test_state_check_raises_on_a_bad_particle(field, index, value, what):
    st = checked_state()
    st.fields[field].reshape(N, -1)[index, 0] = value
    pid = int(st.fields["id"][index])
    with pytest.raises(SimulationDiverged, match=what) as info:
        run_tool("check.state", st, rho_min=0.8, rho_max=1.2)
    assert f"particle {pid} " in str(info.value)
    assert "step 3" in str(info.value)


@tool("check.state")
def test_state_check_saves_the_last_good_state(tmp_path):
    st = checked_state()
    st.fields["u"][0, 1] = np.nan
    ctx = context(out_dir=tmp_path)
    with pytest.raises(SimulationDiverged, match="last_good_state.h5"):
        run_tool("check.state", st, ctx)
    good, _ = load_checkpoint(tmp_path / "last_good_state.h5")
    assert np.array_equal(good.fields["r"], st.fields["r_n"])
    assert np.array_equal(good.fields["u"], st.fields["u_n"])
    assert np.array_equal(good.fields["rho"], st.fields["rho_n"])
    assert good.scalars["step"] == 2 and good.scalars["t"] == pytest.approx(0.2)


@tool("check.state")
def test_state_check_rejects_ratios_not_around_one():
    with pytest.raises(ValueError, match="rho_min"):
        make_tool("check.state", rho_min=1.1, rho_max=2.0)


@tool("check.energy")
def test_energy_check_passes_within_the_allowed_change():
    st = checked_state()
    for change in (0.0, 0.5, -0.99, 1.0):
        st.scalars["dE_total_star"] = change
        run_tool("check.energy", st, max_change=1.0)


@tool("check.energy")
@pytest.mark.parametrize("change", [1.5, -2.0, np.inf, np.nan])
def test_energy_check_raises_beyond_the_allowed_change(change, tmp_path):
    st = checked_state()
    st.fields["u"][11] = [30.0, 40.0]  # the fastest particle, |u| = 50
    st.scalars["dE_total_star"] = change
    with pytest.raises(SimulationDiverged, match="unstable") as info:
        run_tool("check.energy", st, context(out_dir=tmp_path), max_change=1.0)
    assert f"particle {int(st.fields['id'][11])} at |u| = 50" in str(info.value)
    good, _ = load_checkpoint(tmp_path / "last_good_state.h5")
    assert np.array_equal(good.fields["u"], st.fields["u_n"])
