"""Walls: geometry, the wall state, the energy booked through the walls, the schemes never
moving walls, kinds in the outputs, and bad input."""
from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from pipesph_walls.booking import booked_energy_change, inner_box
from pipesph_walls.geometry import block, box_overlap_problem, default_layers, tank_walls

from pipesph.api import run
from pipesph.engine.errors import PipelineError, SimulationDiverged
from pipesph.testing import make_state, make_tool, run_tool

TANK = "pipesph_walls:hydrostatic_tank_heun.toml"
TINY = {"nx": 20, "t_end": 0.1, "output_every": 5}  # dx = 0.1 m, about 30 steps


def test_default_layers_cover_the_kernel_support():
    assert default_layers(support=0.2, dx=0.05) == 4       # 2 h at h/dx = 2
    assert default_layers(support=0.4, dx=0.05) == 8       # h/dx = 4
    assert default_layers(support=0.26, dx=0.1) == 3


@pytest.mark.parametrize("ndim", [2, 3])
def test_tank_walls_sit_at_half_spacings_behind_the_surfaces(ndim):
    dx, layers = 0.1, 3
    lo, hi = np.zeros(ndim), np.full(ndim, 1.0)
    r, n = tank_walls(lo, hi, dx, layers, open_top=True)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    inside = np.all((r > lo) & (r < hi), axis=1)
    assert not inside.any()
    assert r[:, -1].max() < hi[-1]  # open top: nothing above the inside
    depth = np.max(np.maximum(lo - r, r - hi), axis=1)  # distance behind the nearest face
    assert np.allclose(np.sort(np.unique(np.round(depth / dx, 9))), np.arange(layers) + 0.5)
    # a closed box has walls above too, and one more band of particles
    r_closed, _ = tank_walls(lo, hi, dx, layers, open_top=False)
    assert r_closed[:, -1].max() > hi[-1] and len(r_closed) > len(r)
    # the inside found again from the particles and their normals (the penetration check)
    got_lo, got_hi = inner_box(r, n, dx)
    assert np.allclose(got_lo, lo, atol=1e-12) and np.allclose(got_hi[:-1], hi[:-1])
    assert got_hi[-1] == np.inf


def test_fluid_blocks_start_half_a_spacing_from_the_walls():
    r = block([0.0, 0.0], [1.0, 0.5], 0.1)
    assert r.shape == (50, 2) and np.isclose(r.min(), 0.05) and np.isclose(r[:, 1].max(), 0.45)
    assert box_overlap_problem([0, 0], [1, 0.5], [0, 0], [1, 1]) is None
    assert "overlaps the walls" in box_overlap_problem([-0.1, 0], [1, 0.5], [0, 0], [1, 1])
    with pytest.raises(ValueError, match="whole number of spacings"):
        block([0, 0], [1.05, 1], 0.1)


@pytest.mark.tool("walls.state")
def test_wall_pressure_continues_the_hydrostatic_field():
    """One wall particle below two fluid particles: p_w = (sum p W + g . sum rho r_wf W) / S."""
    kind = np.array([0, 0, 1], dtype=np.int32)
    u = np.array([[0.3, 0.0], [0.1, 0.0], [0.0, 0.0]])
    st = make_state(kind=kind, u=u, wall_normal=[[0, 0], [0, 0], [0, 1.0]],
                    wall_S=[0, 0, 2.0], wall_pW=[0, 0, 2.0 * 5.0],
                    wall_rhoRW=[[0, 0], [0, 0], [0.0, -2.0 * 1000.0 * 0.1]],
                    wall_uW=[[0, 0], [0, 0], [2.0 * 0.2, 0.0]],
                    rho=[1000.0, 1000.0, 1000.0], p=[5.0, 5.0, 0.0],
                    scalars={"rho0": 1000.0, "h": 0.1})
    from pipesph.physics.kernels import WENDLAND_QUINTIC
    st.resources["kernel"] = WENDLAND_QUINTIC
    tool = make_tool("walls.state", c0=10.0, p0=0.0, gravity=[0.0, -9.81])
    run_tool(tool, st)
    expected = 5.0 + 9.81 * 1000.0 * 0.1  # the wall is 0.1 m below the fluid
    assert st.fields["p"][2] == pytest.approx(expected)
    assert st.fields["rho"][2] == pytest.approx(1000.0 + expected / 100.0)
    np.testing.assert_allclose(st.fields["u_ghost"][2], [-0.2, 0.0])  # 2 u_w - u~ (no-slip)
    np.testing.assert_array_equal(st.fields["u_ghost"][:2], u[:2])  # fluid: its own u
    free = make_tool("walls.state", c0=10.0, p0=0.0, slip="free-slip")
    run_tool(free, st)
    np.testing.assert_allclose(st.fields["u_ghost"][2], [0.2, 0.0])  # tangential kept


@pytest.fixture(scope="module")
def tank(tmp_path_factory):
    out = tmp_path_factory.mktemp("tank") / "run"
    run(TANK, dict(TINY), out_dir=out)
    return out


@pytest.mark.slow
@pytest.mark.tool("case.hydrostatic_tank", "walls.extrapolation", "walls.power",
                  "walls.viscosity_morris", "walls.balance")
def test_the_balance_with_walls_closes_to_round_off(tank):
    with xr.open_dataset(tank / "series.nc") as s:
        scale = float(np.nanmax(np.abs(s["P_wall"]))) + float(np.nanmax(np.abs(s["P_mu"])))
        err = np.nanmax(np.abs(s["balance_error_walls"].values))
        assert scale > 0 and err < 1e-10 * scale, (err, scale)
        # and balance_error alone is the wall power (what the bulk identity does not cover)
        assert np.nanmax(np.abs(s["balance_error"] - s["P_wall"])) < 1e-10 * scale
        # E_total(t) - E_total(0) = integral of the booked powers (P_gradgamma enters with
        # the factor k - 2 = 0)
        drift, change = booked_energy_change(s, "balance_error_walls")
        np.testing.assert_allclose(drift, change, rtol=0, atol=1e-9 * float(s["E_total"][0]))
        assert int(s["n_penetrated"].max()) == 0
        assert float(s["P_wall_ext"].max()) == 0.0  # fixed walls do no work


@pytest.mark.slow
def test_walls_and_kinds_in_the_outputs(tank):
    with xr.open_dataset(tank / "particles.nc") as p:
        assert p["kind"].dims == ("particle",)
        assert list(p["kind"].attrs["flag_values"]) == [0, 1]
        assert p["kind"].attrs["flag_meanings"] == "fluid wall"
        walls = p.where(p.kind == 1, drop=True)
        fluid = p.where(p.kind == 0, drop=True)
        assert walls.sizes["particle"] > 0 and fluid.sizes["particle"] > 0
        # walls never move: the same positions in every snapshot, bit for bit
        assert float(np.abs(walls.x - walls.x.isel(time=0)).max()) == 0.0
        assert float(np.abs(walls.y - walls.y.isel(time=0)).max()) == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["euler", "midpoint", "rk4"])
def test_no_scheme_moves_the_walls(tmp_path, scheme):
    doc = f'''[pipeline]
name = "tank_{scheme}"
extend = ["pipesph_walls:cases/hydrostatic_tank.toml", "pipesph:schemes/{scheme}.toml"]
'''
    path = tmp_path / "tank.toml"
    path.write_text(doc)
    out = tmp_path / "run"
    result = run(path, {"nx": 20, "steps": 4, "output_every": 2}, out_dir=out)
    st = result.state
    walls = st.fields["kind"] != 0
    with xr.open_dataset(out / "particles.nc") as p:
        w0 = p.isel(time=0).where(p.kind == 1, drop=True)
        order = np.argsort(st.fields["id"][walls])
        np.testing.assert_array_equal(st.fields["r"][walls][order][:, 0], w0.x.values)
    np.testing.assert_array_equal(st.fields["u"][walls], 0.0)


def test_the_scheme_protocol_refuses_a_scheme_tool_that_moves_walls(tmp_path):
    from pipesph.tools.schemes import Update

    class UpdateWalls(Update):
        name = "test.update_walls"
        kinds = ("fluid", "wall")

    from pipesph.engine.registry import get_registry
    reg = get_registry().with_tools(UpdateWalls)
    text = '''[pipeline]
name = "x"
extend = ["pipesph:cases/tgv.toml", "pipesph:schemes/euler.toml"]
[[edit]]
op = "replace"
target = "update"
  [[edit.tools]]
  id = "update"
  tool = "test.update_walls"
'''
    from pipesph.engine.build import build_pipeline
    from pipesph.engine.loader import load_text

    doc = load_text(text, str(tmp_path / "x.toml"))
    with pytest.raises(PipelineError, match="never integrate wall particles"):
        build_pipeline(doc, reg)


@pytest.mark.parametrize("override, message", [
    ({"nx": 20, "layers": 2}, "cannot hold the kernel support"),
    ({"nx": 20, "H": 1.5}, "overlaps the walls"),
    ({"nx": 16}, "not a whole number of spacings"),
])
def test_bad_geometry_is_an_input_error(tmp_path, override, message):
    from pipesph.api import load

    params = {k: v for k, v in override.items() if k != "layers"}
    doc = '''[pipeline]
name = "bad"
extend = ["pipesph_walls:cases/hydrostatic_tank.toml", "pipesph:schemes/heun.toml"]
'''
    if "layers" in override:
        doc += f'''[[edit]]
op = "set"
target = "case"
params = {{ layers = {override["layers"]} }}
'''
    path = tmp_path / "bad.toml"
    path.write_text(doc)
    with pytest.raises(PipelineError, match=message) as info:
        load(path, params)
    assert "case" in str(info.value)


@pytest.mark.tool("walls.penetration")
def test_a_fluid_particle_behind_a_wall_stops_the_run():
    r, n = tank_walls([0.0, 0.0], [1.0, 1.0], 0.1, 2)
    fluid = np.array([[0.5, 0.5], [0.5, -0.01]])  # the second one is below the floor
    kind = np.r_[np.zeros(2), np.ones(len(r))].astype(np.int32)
    normals = np.r_[np.zeros((2, 2)), n]
    st = make_state(r=np.r_[fluid, r], kind=kind, wall_normal=normals,
                    scalars={"t": 0.25, "step": 7, "dx": 0.1})
    with pytest.raises(SimulationDiverged, match=r"1 fluid particle\(s\) crossed a wall surface "
                                                 r"at step 7, t = 0.25 s"):
        run_tool(make_tool("walls.penetration"), st)
    assert st.scalars["n_penetrated"] == 1
    assert st.scalars["penetration_depth"] == pytest.approx(0.1)  # 0.01 m below, dx 0.1 m
    st = make_state(r=np.r_[fluid, r], kind=kind, wall_normal=normals,
                    scalars={"t": 0.25, "step": 7, "dx": 0.1})
    run_tool(make_tool("walls.penetration", tolerance=0.2), st)  # within the tolerance
    assert st.scalars["n_penetrated"] == 0
    assert st.scalars["penetration_depth"] == pytest.approx(0.1)


@pytest.mark.slow
@pytest.mark.tool("case.dam_break")
def test_the_dam_break_balance_closes_with_shifting_and_gravity(tmp_path):
    """pipelines/dam_break.toml as shipped (walls, gravity, shifting), a few steps: the
    change of E_total is the integral of the booked powers plus the shift's energy."""
    from pathlib import Path

    pipeline = Path(__file__).resolve().parents[3] / "pipelines" / "dam_break.toml"
    out = tmp_path / "run"
    run(pipeline, {"nx": 10, "steps": 30, "output_every": 10}, out_dir=out)
    with xr.open_dataset(out / "series.nc") as s:
        drift, booked = booked_energy_change(s, "balance_error_walls")
        # the shift comes after the energies of its step: E_total sees it one record later
        expected = booked + s["E_shift"].values[:-1]
        assert float(np.abs(s["E_shift"]).max()) > 0  # the shift did move the fluid
        np.testing.assert_allclose(drift, expected, rtol=0,
                                   atol=1e-9 * float(s["E_total"][0]))


@pytest.mark.slow
@pytest.mark.tool("case.dam_break", "term.shifting_wall_normal")
def test_skipping_wall_wall_pairs_changes_no_fluid_value_by_a_bit(tmp_path):
    """walls.toml sets ``wall_pairs = false`` on the rates' sums: the dam break as shipped
    (walls, gravity, shifting near the walls by the walls' normal) gives the same fluid
    state to the bit as with every pair summed; only the walls' own (unread) sums differ."""
    from pathlib import Path

    pipeline = Path(__file__).resolve().parents[3] / "pipelines" / "dam_break.toml"
    every_pair = tmp_path / "every_pair.toml"
    every_pair.write_text('[pipeline]\ndescription = "every pair"\n[[edit]]\nop = "set"\n'
                          'target = "sums"\nparams = { wall_pairs = true }\n')
    states = []
    for name, mods in [("skip", ()), ("every", (str(every_pair),))]:
        st = run(pipeline, {"nx": 8, "steps": 12, "output_every": 100},
                 out_dir=tmp_path / name, modifiers=mods).state
        order = np.argsort(st.fields["id"])
        states.append({k: np.asarray(v)[order] for k, v in st.fields.items()})
    skip, every = states
    fluid = skip["kind"] == 0
    for name in ("r", "u", "rho", "p", "shift", "e_gradgamma"):
        np.testing.assert_array_equal(skip[name][fluid], every[name][fluid], err_msg=name)
    assert np.abs(skip["shift"][fluid]).max() > 0  # the fluid did shift
    # the walls' own Shepard sums did change: the pairs were skipped
    assert not np.array_equal(skip["gamma"][~fluid], every["gamma"][~fluid])


def test_the_wall_powers_come_from_the_analysis_and_the_steps_skip_them(tmp_path):
    """walls.balance declares the per-particle wall powers ``keeps_from_copy``: the live
    state takes them from the analysis copy at t*, so the final state sums to the booked
    P_wall, P_wall_mu and P_wall_ext_mu of series.nc, and the scheme's own rate evaluations
    skip the walls.power term (nothing reads it there)."""
    from pipesph.engine.build import build_pipeline
    from pipesph.engine.loader import load_document
    from pipesph.engine.tool import walk

    pipeline = "pipesph_walls:dam_break_heun.toml"
    over = {"nx": 8, "steps": 6, "output_every": 2}
    root = build_pipeline(load_document(pipeline, over)).root
    skipped = {t.id: t.skipped_terms() for t in walk(root) if getattr(t, "skipped_terms", None)}
    for evaluation in ("time.integrate.eval_n.sums", "time.integrate.eval_predicted.sums"):
        assert f"{evaluation}.wall_power" in skipped[evaluation]
    assert not any("wall_power" in term
                   for term in skipped["time.analysis.at_midpoint.eval_mid.sums"])
    state = run(pipeline, over, out_dir=tmp_path / "run").state
    fluid = state.fields["kind"] == 0
    with xr.open_dataset(tmp_path / "run" / "series.nc") as s:
        booked = s.isel(time=-1)
        for field, scalar in [("wall_power", "P_wall"), ("wall_power_mu", "P_wall_mu"),
                              ("wall_power_ext_mu", "P_wall_ext_mu")]:
            values = np.asarray(state.fields[field])[fluid]
            assert abs(values.sum() - float(booked[scalar])) <= 1e-12 * np.abs(values).sum()
        assert np.abs(state.fields["wall_power"]).max() > 0


@pytest.mark.slow
@pytest.mark.tool("case.lid_driven_cavity")
def test_the_lid_keeps_its_speed_and_does_work_on_the_fluid(tmp_path):
    out = tmp_path / "run"
    result = run("pipesph_walls:lid_driven_cavity_heun.toml",
                 {"nx": 10, "steps": 20, "output_every": 10}, out_dir=out)
    st = result.state
    walls = st.fields["kind"] != 0
    above = walls & (st.fields["r"][:, 1] > 1.0)
    # the lid spans the cavity; the corner blocks above the side walls rest (lid_corners)
    lid = above & np.all((st.fields["r"][:, :1] > 0.0) & (st.fields["r"][:, :1] < 1.0), axis=1)
    assert (above & ~lid).sum() > 0
    assert lid.sum() > 0
    np.testing.assert_array_equal(st.fields["u"][lid], [[1.0, 0.0]] * int(lid.sum()))
    np.testing.assert_array_equal(st.fields["u"][walls & ~lid], 0.0)
    with xr.open_dataset(out / "series.nc") as s:
        assert float(s["P_wall_ext"][1:].min()) > 0  # the lid drives the fluid
        assert float(s["E_k"][-1]) > 0
        scale = float(np.nanmax(np.abs(s["P_wall_ext"])))
        assert np.nanmax(np.abs(s["balance_error_walls"].values)) < 1e-10 * scale


def _poiseuille_l1(tmp_path, nx):
    """L1 error of u over the fluid against the analytic start-up (Morris et al. 1997) at
    the run's last snapshot, relative to the mean |u|; and max |v| / max |u|."""
    from pipesph_walls.channel import poiseuille_velocity

    out = tmp_path / f"pois{nx}"
    run("pipesph_walls:poiseuille_heun.toml", {"nx": nx, "t_end": 1.0, "output_every": 1000},
        out_dir=out)
    with xr.open_dataset(out / "particles.nc") as ds:
        last = ds.isel(time=-1)
        fluid = ds["kind"].values == 0
        y, u, v = (last[k].values[fluid] for k in ("y", "u", "v"))
        exact = poiseuille_velocity(y, float(last["time"]), g=0.8, nu=0.1, H=1.0)
    return float(np.abs(u - exact).mean() / np.abs(exact).mean()), float(np.abs(v).max()
                                                                         / np.abs(u).max())


@pytest.mark.slow
@pytest.mark.tool("case.poiseuille")
def test_poiseuille_start_up_converges_to_the_analytic_profile(tmp_path):
    """The no-slip wall viscosity against the analytic start-up of plane Poiseuille flow
    (driven from rest, to t = 1 s, about 40% of the way to steady): the L1 error falls with
    resolution and is below 2% at 20 particles across the channel; the flow stays parallel."""
    coarse, _ = _poiseuille_l1(tmp_path, 10)
    fine, v_fine = _poiseuille_l1(tmp_path, 20)
    assert fine < 0.02
    assert fine < 0.6 * coarse
    assert v_fine < 0.01


def test_gravity_in_a_fully_periodic_box_without_walls_is_warned():
    from pipesph.engine.build import build_pipeline
    from pipesph.engine.loader import load_document

    doc = load_document("pipesph:tgv_heun.toml", {"gravity": [0.0, -9.81]})
    lines = build_pipeline(doc).document["warnings"]
    assert sum("key 'gravity'" in line and "periodic along every axis" in line
               for line in lines) == 1
    walls = build_pipeline(load_document("pipesph_walls:poiseuille_heun.toml")).document
    assert not any("key 'gravity'" in line for line in walls["warnings"])


@pytest.mark.slow
@pytest.mark.tool("case.hydrostatic_tank")
def test_the_energy_exact_midpoint_closes_the_tank_balance_to_round_off(tmp_path):
    """Energy-exact midpoint in the tank: P_Dt vanishes, and from series.nc E_total(t) -
    E_total(0) equals the integral of the booked wall power (plus P_c_quad, P_g_pos) to
    1e-10 of rho0 g H^2 L (the issue's bound); the wall exchange itself is not zero."""
    out = tmp_path / "run"
    run("pipesph_walls:hydrostatic_tank_exact.toml", {"nx": 20, "t_end": 0.1,
                                                       "output_every": 100}, out_dir=out)
    with xr.open_dataset(out / "series.nc") as s:
        dt = s["dt"].values[1:]
        drift, booked = booked_energy_change(s)
        wall = np.cumsum(s["P_wall"].values[1:] * dt)
        p_dt = float(np.abs(s["P_Dt"]).max())
    scale = 1000.0 * 1.0 * 0.9**2 * 2.0  # rho0 g H^2 L of the case's defaults [J per m]
    assert np.abs(drift - booked).max() <= 1e-10 * scale
    assert p_dt * 0.1 <= 1e-10 * scale
    assert np.abs(wall).max() > 1e3 * 1e-10 * scale  # what the walls exchange is measurable
