"""Density re-initialisation (pipesph/tools/density.py, pipesph:modifiers/density_reinit.toml):
the summation density of a lattice is rho0, a uniform drift is removed, the energy it takes
is booked, and the books close from series.nc alone."""
from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from pipesph.api import run
from pipesph.engine.state import Box
from pipesph.testing import booked_jumps, interactions, rates_state, run_tool
from pipesph.tools.analysis import compressibility_energy

MODIFIER = "pipesph:modifiers/density_reinit.toml"


def drifted_lattice(n=16, drift=0.02, h_over_dx=2.0):
    """A periodic n x n lattice of unit density whose integrated density drifted by +drift."""
    dx = 1.0 / n
    x = (np.arange(n) + 0.5) * dx
    r = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)
    box = Box(lo=np.zeros(2), hi=np.ones(2), periodic=np.array([True, True]))
    st = rates_state(r, np.zeros_like(r), np.full(n * n, 1.0 + drift), np.full(n * n, dx * dx),
                     box=box, h=h_over_dx * dx)
    st.fields["kind"] = np.zeros(n * n, dtype=np.int32)
    st.scalars["dx"] = dx
    st.scalars["step"] = 0
    return st


@pytest.mark.tool("density.reinitialise", "term.summation_density")
def test_a_uniform_drift_is_removed_and_its_energy_booked():
    st = interactions(drifted_lattice(), ["term.summation_density", "term.shepard"])
    # the kernel's sum over the lattice: 0.12% above 1 for the Wendland quintic at h/dx 2
    from pipesph.tools.density import lattice_sum
    s = lattice_sum(st.resources["kernel"], st.scalars["h"], 1.0 / 16, 2)
    assert 1.0005 < s < 1.002
    np.testing.assert_allclose(st.fields["rho_sum"], s, rtol=1e-12)
    c0, p0 = 10.0, 0.5
    before = compressibility_energy(st.fields["m"], st.fields["rho_dev"], 1.0, c0, p0)
    run_tool("density.reinitialise", st, c0=c0, p0=p0)
    after = compressibility_energy(st.fields["m"], st.fields["rho_dev"], 1.0, c0, p0)
    np.testing.assert_allclose(st.fields["rho"], 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(st.fields["rho_dev"], st.fields["rho"] - 1.0, atol=1e-15)
    assert after < before  # the drift's E_c goes
    assert st.scalars["dE_reinit"] == pytest.approx(after - before, rel=1e-12)
    assert st.scalars["E_reinit"] == st.scalars["dE_reinit"]
    assert st.scalars["n_reinit"] == st.n


@pytest.mark.tool("density.reinitialise")
def test_the_mean_mode_removes_the_drift_and_keeps_the_pattern():
    st = interactions(drifted_lattice(), ["term.summation_density", "term.shepard"])
    pattern = 1e-3 * np.sin(np.arange(st.n))
    st.fields["rho_dev"] = st.fields["rho_dev"] + pattern
    st.fields["rho"] = 1.0 + st.fields["rho_dev"]
    before = st.fields["rho_dev"].copy()
    run_tool("density.reinitialise", st, c0=10.0, mode="mean")
    after = st.fields["rho_dev"]
    assert after.mean() == pytest.approx(0.0, abs=1e-12)  # the lattice's mean: rho0
    np.testing.assert_allclose(after - before, (after - before)[0], atol=1e-15)  # one shift
    np.testing.assert_allclose(st.fields["rho"], 1.0 + after, atol=1e-15)


@pytest.mark.tool("density.reinitialise")
def test_rows_below_gamma_min_and_walls_keep_their_density():
    st = interactions(drifted_lattice(), ["term.summation_density", "term.shepard"])
    st.fields["gamma"][:10] = 0.5        # as if on a free surface
    st.fields["kind"][10:20] = 1         # walls
    run_tool("density.reinitialise", st, c0=10.0, gamma_min=0.9)
    kept = np.zeros(st.n, dtype=bool)
    kept[:20] = True
    np.testing.assert_array_equal(st.fields["rho"][kept], 1.02)
    np.testing.assert_allclose(st.fields["rho"][~kept], 1.0, atol=1e-12)
    assert st.scalars["n_reinit"] == st.n - 20


def test_the_books_close_with_the_reinitialisations_energy(tmp_path):
    """From series.nc alone: E_total(t_n) - E_total(0) = E_reinit(t_{n-1}) to round-off with
    the energy-exact midpoint, on a slightly disordered vortex (the first re-initialisation moves the
    density to what the disordered positions imply: a large, booked change)."""
    params = {"nx": 12, "h_over_dx": 2.0, "t_end": 0.05, "perturbation": 0.02, "reinit_every": 4,
              "output_every": 10**6}
    run("pipesph:tgv_implicit_midpoint.toml", params, out_dir=tmp_path,
        modifiers=["pipesph:modifiers/energy_exact.toml", MODIFIER])
    drift, booked, steps = booked_jumps(tmp_path, "E_reinit")
    with xr.open_dataset(tmp_path / "series.nc") as s:
        n_reinit = s["n_reinit"].values
    assert np.abs(drift).max() > 1e-4   # the re-initialisation changes the energy ...
    assert np.abs(drift[1:] - booked[:-1]).max() < 1e-10  # ... and the books close
    # it ran at the multiples of 4 only: E_reinit changes at those records alone
    changed = steps[1:][np.diff(booked) != 0]
    assert len(changed) > 0 and np.all(changed % 4 == 0)
    assert n_reinit.max() == 144


@pytest.mark.tool("density.reinitialise")
@pytest.mark.parametrize("tool_every, ok", [(6, True), (4, False)])
def test_a_reinitialisation_between_the_summations_is_refused_at_load(tmp_path, tool_every, ok):
    """The tool re-initialises at the multiples of its own ``every``; the summation runs in a
    loop.every block of the modifier's ``reinit_every``: unless the first is a multiple of the
    second, some re-initialisations would read an older step's rho_sum (exit 2 at load)."""
    edit = tmp_path / "every.toml"
    edit.write_text('[pipeline]\ndescription = "the tool\'s every apart from the block\'s"\n'
                    f'[[edit]]\nop = "set"\ntarget = "reinit_density"\n'
                    f'params = {{ every = {tool_every} }}\n')
    params = {"nx": 12, "h_over_dx": 2.0, "t_end": 1e-3, "reinit_every": 3,
              "output_every": 10**6}
    modifiers = [MODIFIER, str(edit)]
    if ok:
        run("pipesph:tgv_heun.toml", params, out_dir=tmp_path / "out", modifiers=modifiers)
        return
    with pytest.raises(Exception, match=r"key 'every'.*every 4 steps.*every 3 steps"):
        run("pipesph:tgv_heun.toml", params, out_dir=tmp_path / "out", modifiers=modifiers)
