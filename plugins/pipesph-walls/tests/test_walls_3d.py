"""Walls in 3-D: the books close with fixed walls (energy-exact midpoint, to the issue's
1e-10 of rho0 g H^2 L W), with gravity (the dam break, Heun), and with a moving wall
(the lid-driven cavity in a cube, which is also mirror-symmetric about y = L/2)."""
from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from pipesph_walls.booking import booked_energy_change

from pipesph.api import run

GRAVITY_3D = [0.0, 0.0, -1.0]


@pytest.mark.slow
@pytest.mark.tool("case.hydrostatic_tank", "walls.balance")
def test_the_energy_exact_midpoint_closes_the_3d_tank_balance_to_round_off(tmp_path):
    out = tmp_path / "run"
    run("pipesph_walls:hydrostatic_tank_exact.toml",
        {"ndim": 3, "gravity": GRAVITY_3D, "nx": 20, "t_end": 0.05, "output_every": 100},
        out_dir=out)
    with xr.open_dataset(out / "series.nc") as s:
        drift, booked = booked_energy_change(s, "balance_error_walls")
        wall = np.cumsum(s["P_wall"].values[1:] * s["dt"].values[1:])
        assert int(s["n_penetrated"].max()) == 0
        assert float(s["P_wall_ext"].max()) == 0.0          # fixed walls do no work
        p_dt = float(np.abs(s["P_Dt"]).max())
    with xr.open_dataset(out / "particles.nc") as p:
        walls = p.where(p.kind == 1, drop=True)
        assert float(np.abs(walls.z - walls.z.isel(time=0)).max()) == 0.0
        assert float(np.abs(walls.w).max()) == 0.0
    scale = 1000.0 * 1.0 * 0.9**2 * 2.0 * 0.5  # rho0 g H^2 L W of the case's defaults [J]
    assert np.abs(drift - booked).max() <= 1e-10 * scale
    assert p_dt * 0.05 <= 1e-10 * scale
    assert np.abs(wall).max() > 1e3 * 1e-10 * scale         # the walls' exchange is measurable


@pytest.mark.slow
@pytest.mark.tool("case.dam_break")
def test_the_3d_dam_break_books_close_with_gravity(tmp_path):
    out = tmp_path / "run"
    run("pipesph:dam_break_3d.toml", {"nx": 4, "steps": 12, "output_every": 4}, out_dir=out)
    with xr.open_dataset(out / "series.nc") as s:
        drift, booked = booked_energy_change(s, "balance_error_walls")
        assert float(s["E_k"][-1]) > 0                     # the column has started to move
        assert int(s["n_penetrated"].max()) == 0
        np.testing.assert_allclose(drift, booked, rtol=0, atol=1e-9 * float(s["E_total"][0]))


@pytest.fixture(scope="module")
def cavity_3d(tmp_path_factory):
    out = tmp_path_factory.mktemp("cavity3d") / "run"
    result = run("pipesph_walls:lid_driven_cavity_heun.toml",
                 {"ndim": 3, "nx": 6, "steps": 16, "output_every": 8}, out_dir=out)
    return result, out


@pytest.mark.slow
@pytest.mark.tool("case.lid_driven_cavity")
def test_the_3d_lid_keeps_its_speed_and_its_work_is_booked(cavity_3d):
    result, out = cavity_3d
    f = result.state.fields
    walls = f["kind"] != 0
    above = walls & (f["r"][:, 2] > 1.0)
    # the lid spans the cavity; the corner blocks above the side walls rest (lid_corners)
    lid = above & np.all((f["r"][:, :2] > 0.0) & (f["r"][:, :2] < 1.0), axis=1)
    assert (above & ~lid).sum() > 0
    assert lid.sum() > 0
    np.testing.assert_array_equal(f["u"][lid], [[1.0, 0.0, 0.0]] * int(lid.sum()))
    np.testing.assert_array_equal(f["u"][walls & ~lid], 0.0)
    with xr.open_dataset(out / "series.nc") as s:
        assert float(s["P_wall_ext"][1:].min()) > 0        # the lid drives the fluid
        drift, booked = booked_energy_change(s, "balance_error_walls")
        scale = float(np.nanmax(np.abs(s["P_wall_ext"])))
        assert np.nanmax(np.abs(s["balance_error_walls"].values)) < 1e-10 * scale
        np.testing.assert_allclose(drift, booked, rtol=0, atol=1e-10 * float(np.abs(s["E_total"]).max()))


@pytest.mark.slow
@pytest.mark.tool("case.lid_driven_cavity")
def test_the_3d_cavity_is_mirror_symmetric_about_its_mid_plane(cavity_3d):
    """The lid moves along x: the flow is the same under y -> L - y with v -> -v. Each fluid
    particle's mirror image is a fluid particle; their x, z, u, w agree and v is opposite,
    to round-off of the velocity scale U = 1."""
    _, out = cavity_3d
    with xr.open_dataset(out / "particles.nc") as p:
        fluid = p["kind"].values == 0
        first, last = p.isel(time=0), p.isel(time=-1)
        start = np.stack([first[k].values[fluid] for k in ("x", "y", "z")], axis=1)
        r = np.stack([last[k].values[fluid] for k in ("x", "y", "z")], axis=1)
        u = np.stack([last[k].values[fluid] for k in ("u", "v", "w")], axis=1)
    n = 6                                                   # nx: the lattice (i + 1/2) / n
    key = np.rint(start * n - 0.5).astype(int)
    index = {tuple(k): i for i, k in enumerate(key)}
    assert len(index) == n**3
    partner = np.array([index[(k[0], n - 1 - k[1], k[2])] for k in key])
    flip = np.array([1.0, -1.0, 1.0])
    assert np.abs(u).max() > 1e-3                           # the flow has started
    np.testing.assert_allclose(u[partner] * flip, u, rtol=0, atol=1e-12)
    r_m = r[partner].copy()
    r_m[:, 1] = 1.0 - r_m[:, 1]
    np.testing.assert_allclose(r_m, r, rtol=0, atol=1e-12)
