"""The delta+-SPH shifting plugin: what the shift does to a particle set, its free-surface
treatment and cap, that it changes no energy, and that it composes with every scheme.

Hand-made states go through ``pipesph.testing`` (search, one fused group with the shifting
sums, then ``shifting.apply``); the pipeline tests run a few steps of the shipped files.
"""
from __future__ import annotations

import numpy as np
import pipesph_shifting.plugin as plugin
import pytest
import xarray as xr

from pipesph.api import run
from pipesph.engine.state import Box
from pipesph.physics.kernels import WENDLAND_QUINTIC
from pipesph.testing import (
    booked_jumps,
    context,
    in_original_order,
    make_state,
    make_tool,
    rates_state,
    run_tool,
    use_plugin,
)

MODIFIER = "pipesph_shifting:shifting.toml"
TINY = {"nx": 16, "t_end": 0.004, "output_every": 10**6, "checkpoint_every": 10**6}


@pytest.fixture(autouse=True, scope="module")
def registered():
    with use_plugin(plugin, name="shifting") as reg:
        yield reg


def lattice(n, dx, jitter=0.0, seed=0, periodic=True, pad=0.0):
    rng = np.random.default_rng(seed)
    xs = (np.arange(n) + 0.5) * dx
    r = np.array([(x, y) for y in xs for x in xs])
    r = r + jitter * dx * rng.uniform(-1.0, 1.0, r.shape)
    lo, hi = np.full(2, -pad), np.full(2, n * dx + pad)
    box = Box(lo, hi, np.full(2, periodic))
    return r, box


def state_for(r, box, dx, hdx=2.0, u=None):
    n = len(r)
    u = np.zeros((n, 2)) if u is None else u
    st = rates_state(r, u, np.ones(n), np.full(n, dx * dx), box, h=hdx * dx)
    st.scalars.update(dx=dx, dt=0.1 * dx, rho0=1.0)
    return st


def shift_once(st, hdx=2.0, **params):
    """Search, the sums the modifier adds (plus grad_gamma), then shifting.apply (the surface
    flags start at 0, then each call leaves them for the next)."""
    ctx = context(2)
    if "surface_flag" not in st.fields:
        run_tool("shifting.init_flags", st, ctx)
    run_tool("neighbours.cell_list", st, ctx)
    body = [make_tool("term.shepard_gradient", ctx, id="gg"),
            make_tool("term.shepard", ctx, id="g"),
            make_tool("term.surface_proximity", ctx, id="near"),
            make_tool("term.shifting_repulsion", ctx, id="rep", h_over_dx=hdx),
            make_tool("term.shifting_wall_normal", ctx, id="wall_normal")]
    if params.get("correct"):
        body.append(make_tool("term.shifting_gradients", ctx, id="grads"))
    run_tool(make_tool("sph.interactions", ctx, body=body, id="sums"), st, ctx)
    run_tool(make_tool("shifting.apply", ctx, id="apply", **params), st, ctx)
    return in_original_order(st, "shift")


def nearest(r, box):
    """Smallest pair distance (brute force with the periodic images)."""
    best = np.inf
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            d = r[:, None, :] - r[None, :, :] - np.array([sx, sy]) * box.length
            dist = np.sqrt((d ** 2).sum(-1))
            if sx == sy == 0:
                np.fill_diagonal(dist, np.inf)
            best = min(best, dist.min())
    return best


@pytest.mark.tool("shifting.apply", "term.shifting_repulsion", "term.surface_proximity",
                  "shifting.init_flags")
def test_a_perfect_lattice_is_not_shifted():
    dx = 0.05
    r, box = lattice(20, dx)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    shift = shift_once(st)
    assert np.abs(shift).max() < 1e-14 * dx  # grad_gamma and the repulsion vanish by symmetry


def test_shifting_spreads_a_disordered_lattice():
    """Repeated shifts (particles otherwise at rest) push the closest pairs apart and smooth
    the Shepard factor; the shift is along -grad(gamma), towards emptier space."""
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.25, seed=4)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    d0 = nearest(r, box)
    g_spread = []
    for _ in range(30):
        shift_once(st)
        g_spread.append(np.std(st.fields["gamma"]))
    r1 = in_original_order(st, "r")
    # measured: 0.55 dx -> 0.90 dx, std(gamma) 0.034 -> 0.0007 (strength 5 overshoots: the
    # cap then holds it at ~0.8 dx)
    assert d0 < 0.6 * dx and nearest(r1, box) > 0.85 * dx
    assert g_spread[-1] < 0.05 * g_spread[0]
    assert st.scalars["shift_capped"] == 0 and st.scalars["shift_max"] < 0.01


@pytest.mark.tool("shifting.apply", "term.surface_proximity")
def test_surface_particles_and_their_neighbours_move_along_the_surface_only():
    """Sun et al.'s treatment (normal = "none"): on the surface (gamma < 0.8) and within the
    kernel support of a surface particle of the previous shift, no normal shift; splashes
    (gamma < gamma_splash, here 0.5 so that the blob's corners count) do not move; the bulk
    moves freely."""
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.2, seed=2, periodic=False, pad=1.0)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    shift_once(st, normal="none", gamma_splash=0.5)  # the first shift sets the surface flags
    shift = shift_once(st, normal="none", gamma_splash=0.5)
    gamma = in_original_order(st, "gamma")
    gg = in_original_order(st, "grad_gamma")
    near = in_original_order(st, "surface_distance") < st.scalars["support"]
    splash = gamma < 0.5
    assert splash.sum() >= 4  # the corners
    tangential = ~splash & ((gamma < 0.8) | near)
    bulk = ~splash & ~tangential
    assert tangential.sum() > 100 and bulk.sum() > 20  # rows 1-4 from the surface: vicinity
    assert np.all(shift[splash] == 0.0)
    unit = gg[tangential] / np.linalg.norm(gg[tangential], axis=1)[:, None]
    assert np.abs(np.sum(shift[tangential] * unit, axis=1)).max() < 1e-12 * dx
    assert np.linalg.norm(shift[tangential], axis=1).max() > 1e-4 * dx  # they do move
    assert np.linalg.norm(shift[bulk], axis=1).max() > 1e-4 * dx
    # the surface flags are the last shift's gamma < 0.8
    assert np.array_equal(in_original_order(st, "surface_flag"), (gamma < 0.8).astype(float))


def test_inward_normal_shifts_are_kept_on_request_never_outward_ones():
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.2, seed=2, periodic=False, pad=1.0)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    shift_once(st, normal="inward")
    shift = shift_once(st, normal="inward")
    gamma = in_original_order(st, "gamma")
    gg = in_original_order(st, "grad_gamma")
    near = (in_original_order(st, "surface_distance") < st.scalars["support"]) | (gamma < 0.8)
    near &= gamma >= 0.3
    inward = np.sum(shift[near] * gg[near], axis=1) / np.linalg.norm(gg[near], axis=1)
    assert inward.min() > -1e-12 * dx      # never outward through the surface
    assert inward.max() > 1e-4 * dx        # some move inward (away from a squeezed pair)


def test_fickian_normal_mode_removes_the_normal_part_of_the_fickian_term_only():
    """normal = "fickian": near the surface shift = (I - n n) F + T, with F the Fickian part
    -c grad_gamma and T the tensile part -c R T_i, which acts in full (it separates clumps
    whose own gradient would otherwise be taken for the surface normal)."""
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.2, seed=2, periodic=False, pad=1.0)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    shift_once(st, normal="fickian")
    shift = shift_once(st, normal="fickian", max_shift=0.5)
    gamma = in_original_order(st, "gamma")
    gg = in_original_order(st, "grad_gamma")
    rep = in_original_order(st, "shift_repulsion")
    near = ((in_original_order(st, "surface_distance") < st.scalars["support"])
            | (gamma < 0.8)) & (gamma >= 0.3)
    c = 4.0 * st.scalars["h"] ** 2 * np.sqrt(2.0) * st.scalars["dt"] / dx  # U_max = sqrt 2
    n = gg[near] / np.linalg.norm(gg[near], axis=1)[:, None]
    fick = -c * gg[near]
    fick -= np.sum(fick * n, axis=1)[:, None] * n
    expected = fick - c * 0.2 * rep[near]
    assert near.sum() > 100
    assert np.abs(shift[near] - expected).max() < 1e-10 * np.abs(expected).max()
    assert np.abs(np.sum(shift[near] * n, axis=1)).max() > 1e-6 * dx  # T has a normal part


def test_lind_mode_leaves_the_undisturbed_surface_row_alone_and_restores_a_displaced_one():
    """normal = "lind": a surface particle's normal Fickian shift is -c alpha (|grad gamma| -
    beta) along grad gamma, beta that of an undisturbed lattice's surface row: zero on the
    flat rows of a lattice blob (away from its corners), and nonzero once they are
    disturbed; elsewhere the shift is that of "none" (Sun et al.)."""
    dx = 0.05
    r, box = lattice(24, dx, periodic=False, pad=1.0)
    st = state_for(r, box, dx, u=np.ones((len(r), 2)))
    shift = shift_once(st, normal="lind", alpha=0.5)  # (a second one would see row 2 moved)
    gamma = in_original_order(st, "gamma")
    x, y = r[:, 0] / dx, r[:, 1] / dx
    edge = (gamma < 0.8) & (gamma >= 0.3) & (np.minimum(x, 24 - x) > 5) & \
        (np.minimum(y, 24 - y) > 5)  # the flat surface rows, 5 dx from the corners
    edge |= (gamma < 0.8) & ((np.minimum(x, 24 - x) > 5) ^ (np.minimum(y, 24 - y) > 5)) & \
        (np.minimum(np.minimum(x, 24 - x), np.minimum(y, 24 - y)) < 1)
    assert edge.sum() > 40
    assert np.abs(shift[edge]).max() < 1e-9 * dx

    r, box = lattice(20, dx, jitter=0.2, seed=2, periodic=False, pad=1.0)
    shifts = {}
    for mode in ("none", "lind"):
        st = state_for(r.copy(), box, dx, u=np.ones((len(r), 2)))
        shifts[mode] = shift_once(st, normal=mode, max_shift=0.5)
        gamma = in_original_order(st, "gamma")
    surface = (gamma < 0.8) & (gamma >= 0.3)
    assert np.abs(shifts["lind"][surface] - shifts["none"][surface]).max() > 1e-5 * dx
    assert np.array_equal(shifts["lind"][~surface], shifts["none"][~surface])


def test_ops_mode_removes_the_normal_part_in_the_band_only_and_lets_clumps_shift():
    """normal = "ops" (Khayyer et al. 2017): in the band gamma_splash <= gamma < gamma_band
    the whole shift (Fickian and tensile) loses its part along grad gamma; above the band the
    shift is the full one, also next to the surface (no vicinity: it equals "none"'s shift
    where "none" leaves a particle alone and differs where "none" projects a particle only
    for being near the surface)."""
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.2, seed=2, periodic=False, pad=1.0)
    shifts, flags = {}, {}
    for mode in ("ops", "none"):
        st = state_for(r.copy(), box, dx, u=np.ones((len(r), 2)))
        shift_once(st, normal=mode)  # sets the surface flags "none"'s vicinity reads
        st.fields["r"][...] = st.fields["r"] - st.fields["shift"]  # back to the same positions
        shifts[mode] = shift_once(st, normal=mode, gamma_band=0.95, max_shift=0.5)
        flags[mode] = in_original_order(st, "surface_distance") < st.scalars["support"]
    gamma = in_original_order(st, "gamma")
    gg = in_original_order(st, "grad_gamma")
    rep = in_original_order(st, "shift_repulsion")
    c = 4.0 * st.scalars["h"] ** 2 * np.sqrt(2.0) * st.scalars["dt"] / dx  # U_max = sqrt 2
    band = (gamma >= 0.3) & (gamma < 0.95)
    above = gamma >= 0.95
    assert band.sum() > 60 and above.sum() > 60
    n = gg[band] / np.linalg.norm(gg[band], axis=1)[:, None]
    assert np.abs(np.sum(shifts["ops"][band] * n, axis=1)).max() < 1e-12 * dx
    # above the band: the whole shift (R = 0.2, the tool's default)
    full = -c * (gg + 0.2 * rep)
    assert np.abs(shifts["ops"][above] - full[above]).max() < 1e-10 * np.abs(full).max()
    # "none" also projects particles above the band that sit near the surface; "ops" does not
    near_only = above & flags["none"]
    assert near_only.sum() > 10
    assert np.abs(shifts["ops"][near_only] - shifts["none"][near_only]).max() > 1e-6 * dx


def test_the_shift_sums_come_from_the_analysis_and_run_once_per_step():
    """With the analysis on, its copy hands the shift's sums back and no evaluation of the
    step carries the shift's terms (the midpoint's inner ones included); with it off, the
    step's last evaluation does."""
    from pipesph.engine.build import build_pipeline
    from pipesph.engine.loader import load_document
    from pipesph.engine.tool import walk

    terms = {"shift_gamma", "shift_surface", "shift_repulsion"}

    def carriers(pipeline, over):
        pl = build_pipeline(load_document(pipeline, over, [MODIFIER]))
        found = []
        for t in walk(pl.root):
            if getattr(t, "skipped_terms", None) is None or not t.id.startswith("time."):
                continue
            skipped = {s.rsplit(".", 1)[-1] for s in t.skipped_terms()}
            present = {c.id.rsplit(".", 1)[-1] for c in t.body} & terms
            if present - skipped:
                found.append(t.id)
        return found

    assert carriers("pipesph:implicit_midpoint.toml", {}) == [
        "time.analysis.at_midpoint.eval_mid.sums"]
    assert carriers("pipesph:heun.toml", {}) == ["time.analysis.at_midpoint.eval_mid.sums"]
    assert carriers("pipesph:heun.toml", {"analysis": False}) == [
        "time.integrate.eval_predicted.sums"]


def test_every_shift_is_capped():
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.3, seed=1)
    st = state_for(r, box, dx, u=np.full((len(r), 2), 50.0))
    shift = shift_once(st, strength=100.0, max_shift=0.05)
    length = np.linalg.norm(shift, axis=1)
    assert length.max() <= 0.05 * dx * (1 + 1e-12)
    assert st.scalars["shift_capped"] > 0
    assert st.scalars["shift_max"] == pytest.approx(length.max() / dx, rel=1e-12)


def test_shifting_changes_no_energy_and_no_momentum():
    """Positions only: E_k and E_p depend on u, rho and m, which the shift leaves alone."""
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.25, seed=7)
    rng = np.random.default_rng(0)
    st = state_for(r, box, dx, u=rng.normal(size=(len(r), 2)))
    st.fields["rho"][:] = 1.0 + 0.01 * rng.normal(size=len(r))
    st.fields["rho_dev"][:] = st.fields["rho"] - 1.0

    def energies_and_momentum():
        """From the fields in the original particle order (the search reorders them)."""
        fields = {k: in_original_order(st, k) for k in ("u", "rho", "m", "rho_dev")}
        fresh = make_state(2, r=in_original_order(st, "r"), scalars={"rho0": 1.0}, **fields)
        run_tool("eos.linear", fresh, c0=10.0, p0=0.0)
        run_tool("analysis.energies", fresh, c0=10.0, p0=0.0)
        mom = np.sum(fields["m"][:, None] * fields["u"], axis=0)
        return {k: fresh.scalars[k] for k in ("E_k", "E_p", "E_total")}, mom

    ctx = context(2)
    run_tool("neighbours.cell_list", st, ctx)  # reorder once before the reference values
    before, mom = energies_and_momentum()
    r0 = in_original_order(st, "r")
    shift_once(st)
    assert np.abs(in_original_order(st, "r") - r0).max() > 1e-3 * dx
    after, mom_after = energies_and_momentum()
    assert after == before
    assert np.array_equal(mom_after, mom)


@pytest.mark.tool("term.shifting_repulsion")
@pytest.mark.parametrize("pairs", ["both", "once"])
def test_the_repulsion_sum_is_the_same_in_both_loops(pairs):
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.3, seed=3)
    out = {}
    for mode in ("both", pairs):
        st = state_for(r, box, dx)
        ctx = context(2)
        run_tool("neighbours.cell_list", st, ctx)
        body = [make_tool("term.shifting_repulsion", ctx, id="rep")]
        run_tool(make_tool("sph.interactions", ctx, body=body, id="sums", pairs=mode), st, ctx)
        out[mode] = in_original_order(st, "shift_repulsion")
    scale = np.abs(out["both"]).max()
    assert np.abs(out[pairs] - out["both"]).max() <= 1e-12 * scale


@pytest.mark.slow
@pytest.mark.parametrize("pipeline", ["euler.toml", "heun.toml", "implicit_midpoint.toml",
                                      "rk4.toml"])
def test_the_modifier_composes_with_every_scheme(pipeline, tmp_path):
    result = run(f"pipesph:{pipeline}", TINY, out_dir=tmp_path, modifiers=[MODIFIER])
    with xr.open_dataset(tmp_path / "series.nc") as ds:
        shift = ds["shift_max"].values
        assert ds["shift_max"].attrs["units"] == "1"
    assert shift[0] == 0.0 and np.all(shift[1:] > 0) and np.all(shift <= 0.1)
    assert result.state.scalars["step"] == 7  # dt = Co dx / c0 = 6.25e-4 s, the last shortened


@pytest.mark.slow
def test_energy_exact_midpoint_stays_exact_with_shifting(tmp_path):
    """From series.nc alone: E_total(t) - E_total(0) stays at round-off of E_k(0) for the
    energy-exact midpoint while the shift moves the particles (and changes the run)."""
    params = {**TINY, "t_end": 0.01}
    run("pipesph:implicit_midpoint.toml", params, out_dir=tmp_path / "shifted",
        modifiers=["pipesph:modifiers/energy_exact.toml", MODIFIER])
    run("pipesph:implicit_midpoint.toml", params, out_dir=tmp_path / "plain",
        modifiers=["pipesph:modifiers/energy_exact.toml"])
    with xr.open_dataset(tmp_path / "shifted" / "series.nc") as s, \
            xr.open_dataset(tmp_path / "plain" / "series.nc") as p:
        drift = (s["E_total"] - s["E_total"][0]) / s["E_k"][0]
        assert np.abs(drift.values).max() < 1e-10
        assert s["shift_max"].values[1:].min() > 0
        # the shift did change the run
        assert np.abs(s["E_k"].values[-1] - p["E_k"].values[-1]) > 1e-9 * p["E_k"].values[0]


@pytest.mark.slow
def test_a_resumed_run_with_shifting_repeats_the_uninterrupted_one_bit_for_bit(tmp_path):
    """The shift depends on the previous step's surface flags: they travel in the checkpoint,
    so stopping after 4 steps and resuming to 8 gives the state of a run straight to 8."""
    import h5py

    from pipesph.api import resume

    dt = 0.5 * (2.0 / 16) / 100.0
    params = {**TINY, "t_end": 8 * dt}
    run("pipesph:heun.toml", params, out_dir=tmp_path / "straight", modifiers=[MODIFIER])
    run("pipesph:heun.toml", {**params, "t_end": 4 * dt}, out_dir=tmp_path / "stopped",
        modifiers=[MODIFIER])
    resume(tmp_path / "stopped", {"t_end": 8 * dt})
    with h5py.File(tmp_path / "straight" / "checkpoint.h5") as a, \
            h5py.File(tmp_path / "stopped" / "checkpoint.h5") as b:
        assert "surface_flag" in a["fields"]
        for name in a["fields"]:
            assert a["fields"][name][()].tobytes() == b["fields"][name][()].tobytes(), name



# --- the Taylor correction (correct = true) and the energy it books ------------------------

def linear_fields(st, grad_rho, grad_u):
    """rho_dev = grad_rho . r, u = grad_u r (rho = 1 + rho_dev): fields with known gradients;
    m = rho dx^2, so that the volumes m / rho are the lattice's."""
    r = st.fields["r"]
    st.fields["rho_dev"][:] = r @ grad_rho
    st.fields["rho"][:] = 1.0 + st.fields["rho_dev"]
    st.fields["m"][:] = st.fields["rho"] * st.scalars["dx"] ** 2
    st.fields["u"][:] = r @ grad_u.T


def interior(r, n, dx, margin):
    return np.all((r > margin) & (r < n * dx - margin), axis=1)


@pytest.mark.tool("term.shifting_gradients")
def test_the_gradients_of_linear_fields_are_recovered_inside_a_lattice():
    """sum_j (phi_j - phi_i) V_j grad_i W_ij -> grad phi where the kernel support is full."""
    n, dx = 24, 0.05
    r, box = lattice(n, dx, periodic=False)
    st = state_for(r, box, dx)
    grad_rho, grad_u = np.array([0.02, -0.05]), np.array([[0.3, -0.7], [1.1, 0.4]])
    linear_fields(st, grad_rho, grad_u)
    ctx = context(2)
    run_tool("neighbours.cell_list", st, ctx)
    body = [make_tool("term.shifting_gradients", ctx, id="grads")]
    run_tool(make_tool("sph.interactions", ctx, body=body, id="sums"), st, ctx)
    inside = interior(in_original_order(st, "r"), n, dx, margin=4.0 * dx)  # 2h from the edge
    assert inside.sum() > 100
    got = in_original_order(st, "shift_grad_rho")[inside]
    assert np.abs(got - grad_rho).max() < 1e-3 * np.abs(grad_rho).max()
    for c, name in enumerate(("shift_grad_ux", "shift_grad_uy")):
        got = in_original_order(st, name)[inside]
        assert np.abs(got - grad_u[c]).max() < 1e-3 * np.abs(grad_u).max(), name
    assert "shift_grad_uz" not in st.fields  # 2-D: one gradient per velocity component


def test_the_correction_carries_u_and_rho_to_the_new_positions():
    """After the shift, linear u and rho are (nearly) their values at the new positions; the
    uncorrected ones are off by shift . grad. On a lattice jittered by 0.2 dx the SPH
    gradient (no renormalisation) is ~10% off, so ~10% of the mismatch remains."""
    n, dx = 24, 0.05
    r, box = lattice(n, dx, jitter=0.2, seed=5, periodic=False)
    grad_rho, grad_u = np.array([0.02, -0.05]), np.array([[0.3, -0.7], [1.1, 0.4]])
    errors = {}
    for correct in (False, True):
        st = state_for(r, box, dx)
        linear_fields(st, grad_rho, grad_u)
        st.scalars["dt"] = 2.0 * dx  # a large coefficient: shifts well above round-off
        shift_once(st, correct=correct, c0=10.0)
        r_new = in_original_order(st, "r")
        inside = interior(r_new, n, dx, margin=4.0 * dx)
        err_u = in_original_order(st, "u")[inside] - r_new[inside] @ grad_u.T
        err_rho = in_original_order(st, "rho_dev")[inside] - r_new[inside] @ grad_rho
        errors[correct] = (np.abs(err_u).max(), np.abs(err_rho).max())
        rho = in_original_order(st, "rho")
        assert np.array_equal(rho, 1.0 + in_original_order(st, "rho_dev"))
    assert errors[False][0] > 1e-4  # the shift moved the particles across the gradients
    assert errors[True][0] < 0.15 * errors[False][0]
    assert errors[True][1] < 0.15 * errors[False][1]


def test_the_energy_the_correction_adds_is_booked():
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.25, seed=7)
    rng = np.random.default_rng(0)
    st = state_for(r, box, dx, u=rng.normal(size=(len(r), 2)))
    st.fields["rho_dev"][:] = 0.01 * rng.normal(size=len(r))
    st.fields["rho"][:] = 1.0 + st.fields["rho_dev"]

    def total():
        fields = {k: st.fields[k].copy() for k in ("u", "rho", "m", "rho_dev")}
        fresh = make_state(2, r=st.fields["r"].copy(), scalars={"rho0": 1.0}, **fields)
        run_tool("analysis.energies", fresh, c0=10.0, p0=2.0)
        return fresh.scalars["E_total"]

    ctx = context(2)
    run_tool("neighbours.cell_list", st, ctx)
    before = total()
    shift_once(st, correct=True, c0=10.0, p0=2.0)
    booked = st.scalars["dE_shift"]
    assert abs(booked) > 1e-6 * before
    assert total() - before == pytest.approx(booked, rel=1e-9, abs=1e-14 * before)
    assert st.scalars["E_shift"] == booked


def test_with_gravity_the_shift_books_the_change_of_potential_energy():
    dx = 0.05
    r, box = lattice(20, dx, jitter=0.25, seed=7)
    u = np.random.default_rng(1).normal(size=(len(r), 2))
    st = state_for(r, box, dx, u=u)
    g = np.array([0.0, -9.81])
    shift_once(st, gravity=list(g))
    shift = in_original_order(st, "shift")
    expected = -float(np.sum(in_original_order(st, "m") * (shift @ g)))
    assert abs(expected) > 0
    assert st.scalars["dE_shift"] == pytest.approx(expected, rel=1e-12)
    st2 = state_for(r, box, dx, u=u)
    shift_once(st2)
    assert st2.scalars["dE_shift"] == 0.0  # positions only, no gravity: nothing changes


@pytest.mark.slow
def test_energy_exact_midpoint_balance_closes_with_the_corrections_energy(tmp_path):
    """From series.nc alone: E_total(t_n) - E_total(0) = E_shift(t_{n-1}) (the shifts before
    record n) to round-off of E_k(0), while the correction does change the energy."""
    params = {**TINY, "t_end": 0.01, "shift_correct": True}
    run("pipesph:implicit_midpoint.toml", params, out_dir=tmp_path,
        modifiers=["pipesph:modifiers/energy_exact.toml", MODIFIER])
    drift, booked, _steps = booked_jumps(tmp_path, "E_shift")
    assert np.abs(drift).max() > 1e-6   # the correction changes the energy ...
    assert np.abs(drift[1:] - booked[:-1]).max() < 1e-10  # ... and the books close


@pytest.mark.parametrize("walls", ["away", "along"])
def test_near_a_wall_no_fluid_particle_shifts_into_it(walls):
    """A disordered fluid block on four layers of wall particles (kind 1): with ``walls =
    "any"`` some fluid particles within the support of the wall shift into it; with "away"
    none does (shift . n_w <= 0, n_w the direction into the walls), with "along" none moves
    along n_w at all. Walls never shift and are never flagged as a surface."""
    dx = 0.05
    r, box = lattice(24, dx, jitter=0.2, seed=3, periodic=False)
    wall = r[:, 1] < 4 * dx  # the lowest four rows: the wall
    r[wall] = np.round((r[wall] + 0.5 * dx) / dx) * dx - 0.5 * dx  # an ordered wall lattice
    results = {}
    for mode in ("any", walls):
        u = np.where(wall[:, None], 0.0, np.array([1.0, 0.0]))  # the shift scales with u_max
        st = state_for(r.copy(), box, dx, u=u)
        st.fields["kind"][wall] = 1
        results[mode] = (shift_once(st, walls=mode, R=1.0), in_original_order(st, "shift_wall_normal"),
                         in_original_order(st, "surface_flag"))
    shift_any, n_w, _ = results["any"]
    shift, _, flag = results[walls]
    near = ~wall & (np.linalg.norm(n_w, axis=1) > 0)
    assert near.sum() > 50 and not near[r[:, 1] > 10 * dx].any()
    into = np.einsum("ij,ij->i", shift_any, n_w)[near] / np.linalg.norm(n_w[near], axis=1)
    assert into.max() > 1e-3 * dx  # without the treatment some shift into the wall
    along_n = np.einsum("ij,ij->i", shift, n_w)[near] / np.linalg.norm(n_w[near], axis=1)
    assert along_n.max() <= 1e-15 * dx
    if walls == "along":
        assert np.abs(along_n).max() <= 1e-15 * dx
    assert np.array_equal(shift[wall], np.zeros_like(shift[wall]))
    assert not flag[wall].any()
    # far from the wall the two modes shift alike
    far = ~wall & ~near
    np.testing.assert_array_equal(shift[far], shift_any[far])


def test_away_from_walls_is_one_sided_and_any_keeps_the_fluid_on_the_walls():
    """Why the cavity pipeline sets ``shift_walls = "any"``: a fluid layer between two walls
    (periodic along x and through the walls), disturbed before every shift as a flow disturbs
    it. With "any" the shift sees the wall particles in its sums and the first fluid row stays
    at the lattice's distance from the wall surface (dx/2); with "away" (no shift into a wall,
    the part away from it kept) it is carried off the walls and never back (measured: 0.50 ->
    0.69 dx after 100 shifts); "balanced" removes the part into a wall only nearer the wall
    than the lattice's first row, and keeps the row where "any" does."""
    dx = 0.05
    r, box = lattice(24, dx)
    wall = (r[:, 1] < 4 * dx) | (r[:, 1] > 20 * dx)
    gaps = {}
    for mode in ("any", "away", "balanced"):
        rng = np.random.default_rng(5)
        u = np.where(wall[:, None], 0.0, np.array([1.0, 0.0]))  # the shift scales with u_max
        st = state_for(r.copy(), box, dx, u=u)
        st.fields["kind"][wall] = 1
        for _ in range(100):
            fluid = st.fields["kind"] == 0
            st.fields["r"][fluid] += rng.normal(0.0, 0.02 * dx, (int(fluid.sum()), 2))
            shift_once(st, walls=mode, R=1.0, strength=2.0)
        y = np.sort(in_original_order(st, "r")[~wall, 1])
        gaps[mode] = ((y[:24].mean() - 4 * dx) / dx, (20 * dx - y[-24:].mean()) / dx)
        if mode == "balanced":  # nearer than the lattice's first row: nothing into the wall
            n_w = in_original_order(st, "shift_wall_normal")[~wall]
            into = np.einsum("ij,ij->i", in_original_order(st, "shift")[~wall], n_w)
            ref = plugin.lattice_surface_gradient(WENDLAND_QUINTIC, 2.0, 2, from_row=1) / dx
            close = np.linalg.norm(n_w, axis=1) > ref
            assert close.sum() > 5 and into[close].max() <= 1e-12  # round-off of the projection
            assert into[~close].max() > 0.0  # farther ones may move toward the wall
    assert all(abs(g - 0.5) < 0.05 for g in gaps["any"]), gaps
    assert all(abs(g - 0.5) < 0.05 for g in gaps["balanced"]), gaps
    assert all(g > 0.6 for g in gaps["away"]), gaps



@pytest.mark.tool("shifting.apply")
def test_the_surface_threshold_is_checked_against_an_undisturbed_surface_row():
    """lattice_row_shepard is the gamma that term.shepard gives the flat rows of a lattice
    blob (surface row and the next); the default gamma_surface 0.8 holds the surface row at
    h/dx 2 (gamma 0.687) without a word, and at h/dx 1.2 (0.823, above 0.8) a warning names
    the key and the range that would hold it."""
    dx = 0.05
    r, box = lattice(24, dx, periodic=False, pad=1.0)
    st = state_for(r, box, dx)
    shift_once(st)
    gamma = in_original_order(st, "gamma")
    column, row = r[:, 0] / dx - 0.5, r[:, 1] / dx - 0.5  # 0 .. 23
    middle = (column > 6) & (column < 17)  # flat: 6 dx from the corners
    for depth in (0, 1):
        on_row = middle & np.isclose(row, depth)
        assert on_row.sum() == 10
        expected = plugin.lattice_row_shepard(WENDLAND_QUINTIC, 2.0, 2, depth)
        np.testing.assert_allclose(gamma[on_row], expected, rtol=1e-12)
    assert abs(plugin.lattice_row_shepard(WENDLAND_QUINTIC, 2.0, 2, 0) - 0.687) < 5e-4

    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error", plugin.SurfaceThresholdWarning)
        for ndim in (2, 3):
            make_tool("shifting.apply", context(ndim), h_over_dx=2.0)  # no warning
    with pytest.warns(plugin.SurfaceThresholdWarning,
                      match=r"key 'gamma_surface' = 0.8: .* gamma = 0.823 at h/dx = 1.2 .*"
                            r"between 0.85 and 1.02"):
        make_tool("shifting.apply", context(2), h_over_dx=1.2)
