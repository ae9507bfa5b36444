"""A wall moving along itself (the cavity's lid): the continuity sum may see only the normal
part of a wall's velocity (walls.state ``continuity = "normal"``), the lid may end at the
side walls (``lid_corners = "resting"``) and be spun up by walls.motion without moving its
particles (an empty ``displacement``); the books close in every combination."""
from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from pipesph_walls.booking import booked_energy_change

from pipesph.api import run
from pipesph.testing import make_state, make_tool, run_tool

CAVITY = "pipesph_walls:lid_driven_cavity_heun.toml"
TINY = {"nx": 10, "output_every": 100}


@pytest.mark.tool("walls.state")
def test_normal_continuity_keeps_only_the_normal_part_of_the_wall_velocity():
    kind = np.array([0, 1, 1], dtype=np.int32)
    u = np.array([[0.3, 0.2], [1.0, 0.0], [0.6, 0.8]])
    n = np.array([[0.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    st = make_state(kind=kind, u=u, wall_normal=n, wall_S=[0, 1.0, 1.0], wall_pW=[0, 2.0, 2.0],
                    wall_rhoRW=np.zeros((3, 2)), wall_uW=np.zeros((3, 2)),
                    rho=[1.0, 1.0, 1.0], p=[2.0, 0.0, 0.0], scalars={"rho0": 1.0, "h": 0.1})
    from pipesph.physics.kernels import WENDLAND_QUINTIC
    st.resources["kernel"] = WENDLAND_QUINTIC
    run_tool(make_tool("walls.state", c0=10.0, p0=0.0), st)
    np.testing.assert_array_equal(st.fields["u_div"], u)  # "full": the velocity as it is
    run_tool(make_tool("walls.state", c0=10.0, p0=0.0, continuity="normal"), st)
    np.testing.assert_array_equal(st.fields["u_div"][0], u[0])  # fluid: its own u
    np.testing.assert_allclose(st.fields["u_div"][1], [0.0, 0.0], atol=0)  # a sliding lid
    np.testing.assert_allclose(st.fields["u_div"][2], [0.6, 0.0])  # a piston's normal part


@pytest.mark.tool("walls.state")
def test_normal_continuity_in_3d_projects_on_a_diagonal_normal():
    kind = np.array([0, 1], dtype=np.int32)
    u = np.array([[0.1, 0.2, 0.3], [1.0, 0.0, 0.5]])
    n = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, -1.0]]) / np.array([[1.0], [np.sqrt(2.0)]])
    st = make_state(ndim=3, kind=kind, u=u, wall_normal=n, wall_S=[0, 1.0], wall_pW=[0, 2.0],
                    wall_rhoRW=np.zeros((2, 3)), wall_uW=np.zeros((2, 3)), rho=[1.0, 1.0],
                    p=[2.0, 0.0], scalars={"rho0": 1.0, "h": 0.1})
    from pipesph.physics.kernels import WENDLAND_QUINTIC
    st.resources["kernel"] = WENDLAND_QUINTIC
    run_tool(make_tool("walls.state", c0=10.0, p0=0.0, continuity="normal"), st)
    np.testing.assert_array_equal(st.fields["u_div"][0], u[0])
    np.testing.assert_allclose(st.fields["u_div"][1], [0.75, 0.0, 0.75], rtol=1e-15)


def _first_step_density_change(tmp_path, name, **over):
    """max |rho - rho0| over the fluid after one explicit Euler step from rest."""
    euler = tmp_path / "cavity_euler.toml"
    euler.write_text('[pipeline]\nextend = ["pipesph_walls:cases/lid_driven_cavity.toml", '
                     '"pipesph:schemes/euler.toml"]\n')
    st = run(euler, {**TINY, "steps": 1, "lid_corners": "resting", **over},
             out_dir=tmp_path / name).state
    fluid = st.fields["kind"] == 0
    return np.abs(st.fields["rho"][fluid] - 1.0).max()


@pytest.mark.slow
@pytest.mark.tool("walls.velocity_divergence", "case.lid_driven_cavity")
def test_a_lid_ending_at_the_side_walls_is_a_mass_sink_unless_continuity_sees_its_normal_part(
        tmp_path):
    """From rest, a lid that ends at x = 0 and x = L: with its full velocity in the
    continuity sum the fluid at its ends loses (x = 0) and gains (x = L) mass at a rate
    rho U / dx times a kernel factor; with only the normal part nothing compresses the
    fluid at rest (one Euler step sees the rates at t = 0 only)."""
    full = _first_step_density_change(tmp_path, "full", wall_continuity="full")
    normal = _first_step_density_change(tmp_path, "normal", wall_continuity="normal")
    assert full > 1e-3
    assert normal == 0.0, normal


@pytest.mark.slow
@pytest.mark.tool("walls.velocity_divergence", "walls.power")
@pytest.mark.parametrize("ndim", [2, 3])
def test_normal_continuity_with_diagonal_corner_normals_closes_the_books(tmp_path, ndim):
    """The rigid lid (its corner blocks moving, their normals diagonal) with normal
    continuity: u_div is neither 0 nor u_w there, and P_wall still equals balance_error to
    round-off (the run is short: at 50^2 this pairing lets a particle through by 0.03 s)."""
    out = tmp_path / "run"
    res = run(CAVITY, {**TINY, "nx": 10 if ndim == 2 else 6, "ndim": ndim, "steps": 12,
                       "lid_corners": "moving", "wall_continuity": "normal"}, out_dir=out)
    f = res.state.fields
    walls = f["kind"] != 0
    partial = walls & np.any(f["u_div"] != 0.0, axis=1) & np.any(f["u_div"] != f["u"], axis=1)
    assert partial.sum() > 0  # the corner blocks' projected velocity enters the sums
    with xr.open_dataset(out / "series.nc") as s:
        scale = float(np.nanmax(np.abs(s["P_wall_ext"])))
        assert scale > 0
        assert np.nanmax(np.abs(s["balance_error_walls"].values)) < 1e-10 * scale


def _motion_modifier(path, region_lo, region_hi="[2.0, 1e3]", velocity='["1", "0"]',
                     ident="ramp"):
    """A modifier file adding one walls.motion without displacement after the case."""
    path.write_text('[pipeline]\ndescription = "lid motion"\n[[edit]]\nop = "insert_after"\n'
                    f'target = "case"\n  [[edit.tools]]\n  id = "{ident}"\n'
                    f'  tool = "walls.motion"\n  velocity = {velocity}\n'
                    f'  region_lo = {region_lo}\n  region_hi = {region_hi}\n')
    return str(path)


@pytest.mark.slow
@pytest.mark.tool("walls.motion", "walls.velocity_divergence", "walls.power")
def test_a_lid_spun_up_in_place_with_normal_continuity_closes_the_books(tmp_path):
    """walls.motion with no displacement on the lid (0 < x < L above the cavity): the lid's
    particles never move, their velocity follows v(t); with the resting corner blocks and
    normal continuity the balance with the walls' powers still closes to round-off."""
    ramp = _motion_modifier(tmp_path / "ramp.toml", "[0.0, 1.0]", "[1.0, 1e3]",
                            velocity='["min(t / 0.5, 1)", "0"]')
    out = tmp_path / "run"
    res = run(CAVITY, {**TINY, "steps": 20, "lid_corners": "resting",
                       "wall_continuity": "normal"}, out_dir=out, modifiers=[ramp])
    f = res.state.fields
    t = float(res.state.scalars["t"])
    lid = f["moving"] > 0
    assert lid.sum() == 10 * 4  # nx columns, 4 layers
    np.testing.assert_allclose(f["u"][lid], [[t / 0.5, 0.0]] * int(lid.sum()), rtol=1e-14)
    corners = (f["kind"] != 0) & (f["r"][:, 1] > 1.0) & ~lid
    assert corners.sum() > 0 and not np.any(f["u"][corners])  # at rest
    with xr.open_dataset(out / "particles.nc") as ds:
        x = ds["x"].values
        np.testing.assert_array_equal(x[-1][ds["kind"].values != 0],
                                      x[0][ds["kind"].values != 0])  # no wall moved
    with xr.open_dataset(out / "series.nc") as s:
        assert float(s["P_wall_ext"][1:].min()) > 0
        scale = float(np.nanmax(np.abs(s["P_wall_ext"])))
        assert np.nanmax(np.abs(s["balance_error_walls"].values)) < 1e-10 * scale
        drift, booked = booked_energy_change(s, "balance_error_walls")
        np.testing.assert_allclose(drift, booked, rtol=0,
                                   atol=1e-9 * float(np.abs(s["E_total"]).max()))


@pytest.mark.slow
@pytest.mark.tool("walls.motion")
def test_a_wall_in_place_with_a_velocity_across_its_surface_is_warned(tmp_path):
    """The lid's region with its corner blocks (diagonal normals): a velocity along x crosses
    those particles' surfaces; warned once, the run goes on."""
    ramp = _motion_modifier(tmp_path / "ramp.toml", "[-1.0, 1.0]")
    from pipesph_walls.motion import MotionWarning
    with pytest.warns(MotionWarning, match="crosses the surface"):
        run(CAVITY, {**TINY, "steps": 1}, out_dir=tmp_path / "run", modifiers=[ramp])


def test_a_second_wall_motion_is_refused(tmp_path):
    from pipesph.engine.errors import PipelineError

    first = _motion_modifier(tmp_path / "a.toml", "[0.0, 1.0]", ident="first")
    second = _motion_modifier(tmp_path / "b.toml", "[0.0, 1.0]", ident="second")
    with pytest.raises(PipelineError, match="one walls.motion per pipeline"):
        run(CAVITY, {**TINY, "steps": 1}, out_dir=tmp_path / "run", modifiers=[first, second])
