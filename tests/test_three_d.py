"""Three dimensions end to end (issue 25, docs/three_d.md).

* the extruded Taylor-Green vortex (2-D vortices on an nx x nx x nz lattice, periodic in z)
  keeps w = 0 and every field uniform in z to 1e-12 of the velocity scale with every scheme
  (Euler, Heun, RK4, implicit midpoint with bell and Anderson inner solves, the energy-exact
  midpoint), its positions on their lattice planes;
* momentum is conserved to round-off in 3-D (a perturbed lattice: every pair term is
  antisymmetric, so sum m u stays what it was);
* the discrete energy balance (Eq. 38) closes to round-off in 3-D, and the energy-exact
  midpoint keeps E_k + E_c + E_mu constant to its inner tolerance;
* a 3-D run stopped and resumed repeats the uninterrupted run bit for bit;
* particles.nc holds z and w (units, long names, CF axis), particles.vtkhdf 3-D points;
* the 3-D Taylor-Green vortex (Brachet et al.) at a tiny size conserves momentum;
* a sweep over the extruded pipeline runs 3-D points;
* bad input: a 2-D-only case asked for 3-D, and 2 gravity components in 3-D, exit 2 with
  one line naming the file and key.

Sizes are tiny (the extruded lattice 16 x 16 x 7 = 1,792 particles, h = 1.5 dx, a few
steps); every run shares one viscous 3-D fused loop.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest
from conftest import PIPELINES, load_nc

from pipesph.api import load, resume, run
from pipesph.cases.taylor_green import taylor_green_3d_velocity
from pipesph.cli import main
from pipesph.engine.state import Box
from pipesph.report import _slice_3d, load_run, make_report, tgv3d_dissipation
from pipesph.testing import context, make_state, run_tool
from pipesph.tools.output import wrapped_positions

tool = pytest.mark.tool

NX, NZ = 16, 7
SMALL = {"nx": NX, "nz": NZ, "h_over_dx": 1.5, "t_end": 1.0, "steps": 6, "output_every": 3}
SCHEMES = {  # name -> (scheme file, extra overrides, modifiers)
    "euler": ("euler", {}, ()),
    "heun": ("heun", {}, ()),
    "rk4": ("rk4", {}, ()),
    "midpoint": ("midpoint", {}, ()),
    "midpoint_anderson": ("midpoint", {"solver": "anderson", "tolerance": 1e-12,
                                        "iterations": 40}, ()),
    "energy_exact": ("midpoint", {}, ("pipesph:modifiers/energy_exact.toml",)),
}


pytestmark = pytest.mark.usefixtures("one_numba_thread")


# ---------------------------------------------------------------- the cases, tool by tool

def run_case(name, ndim=3, **params):
    st = make_state(ndim=ndim)
    run_tool(name, st, context(ndim), **params)
    return st


@tool("case.taylor_green")
def test_extruded_case_repeats_the_2d_lattice_along_z():
    two = run_case("case.taylor_green", ndim=2, nx=8, L=1.0).fields
    three = run_case("case.taylor_green", nx=8, nz=5, L=1.0).fields
    assert len(three["r"]) == 8 * 8 * 5
    dx = 1.0 / 8
    # lattice order, z fastest: every column is the 2-D particle, bit for bit
    for name, width in (("r", 2), ("u", 2)):
        a = three[name].reshape(8, 8, 5, 3)
        np.testing.assert_array_equal(a[..., :width], np.repeat(
            two[name].reshape(8, 8, 1, 2), 5, axis=2))
    assert np.all(three["u"][:, 2] == 0.0)
    np.testing.assert_allclose(three["r"][:, 2].reshape(-1, 5)[0], (np.arange(5) + 0.5) * dx,
                               rtol=1e-15)
    for name in ("rho", "rho_dev"):
        np.testing.assert_array_equal(three[name].reshape(8, 8, 5),
                                      np.repeat(two[name].reshape(8, 8, 1), 5, axis=2))
    np.testing.assert_allclose(three["m"], three["rho"] * dx**3, rtol=1e-15)
    with pytest.raises(ValueError, match="key 'nz'"):
        run_case("case.taylor_green", ndim=2, nx=8, nz=4)


@tool("case.taylor_green_3d")
def test_taylor_green_3d_initial_state():
    nx, L, V0, rho0, c0, p0 = 8, 0.5, 2.0, 3.0, 20.0, 1.5
    st = run_case("case.taylor_green_3d", nx=nx, L=L, V0=V0, rho0=rho0, c0=c0, p0=p0)
    f = st.fields
    half = np.pi * L
    assert len(f["r"]) == nx**3 and st.box.periodic.all()
    np.testing.assert_allclose(st.box.lo, -half)
    np.testing.assert_allclose(st.box.hi, half)
    x, y, z = (f["r"][:, a] / L for a in range(3))
    np.testing.assert_allclose(f["u"][:, 0], V0 * np.sin(x) * np.cos(y) * np.cos(z), atol=1e-14)
    np.testing.assert_allclose(f["u"][:, 1], -V0 * np.cos(x) * np.sin(y) * np.cos(z), atol=1e-14)
    assert np.all(f["u"][:, 2] == 0.0)
    run_tool("eos.linear", st, context(3), c0=c0, p0=p0)
    p = p0 + rho0 * V0**2 / 16 * (np.cos(2 * x) + np.cos(2 * y)) * (np.cos(2 * z) + 2)
    np.testing.assert_allclose(f["p"], p, rtol=1e-12)
    volume = (2 * half) ** 3
    assert f["m"].sum() == pytest.approx(rho0 * volume, rel=1e-12)
    np.testing.assert_allclose(f["m"] @ f["u"], 0.0, atol=1e-12 * rho0 * volume * V0)
    # E_k per unit volume rho0 V0^2 / 8 on the lattice, as in the continuum
    ek = 0.5 * np.sum(f["m"] * np.sum(f["u"] ** 2, axis=1))
    assert ek / (rho0 * V0**2 * volume) == pytest.approx(0.125, rel=1e-4)
    with pytest.raises(ValueError, match="3-D"):
        run_case("case.taylor_green_3d", ndim=2)


def extruded(tmp_path, scheme: str, overrides: dict, modifiers=()):
    """The extruded case with one scheme file; returns (result, series, particles)."""
    path = tmp_path / f"tgv_extruded_{scheme}.toml"
    path.write_text("[pipeline]\nextend = [\"pipesph:cases/tgv_extruded.toml\", "
                    f"\"pipesph:schemes/{scheme}.toml\"]\n")
    out = tmp_path / "out"
    res = run(path, overrides, out_dir=out, quiet=True, modifiers=list(modifiers))
    return res, load_nc(out / "series.nc"), load_nc(out / "particles.nc")


@pytest.fixture(scope="module")
def schemes(tmp_path_factory):
    out = {}
    for name, (scheme, extra, mods) in SCHEMES.items():
        out[name] = extruded(tmp_path_factory.mktemp(name), scheme, {**SMALL, **extra}, mods)
    return out


def columns(ds, name):
    """particles.nc's ``name`` as (time, nx, nx, nz): the lattice order, z fastest."""
    return ds[name].values.reshape(ds.sizes["time"], NX, NX, NZ)


@pytest.mark.parametrize("name", list(SCHEMES))
def test_extruded_stays_uniform_in_z(schemes, name):
    res, series, parts = schemes[name]
    assert res.steps == SMALL["steps"] and parts.sizes["time"] == 3
    U0 = 1.0
    u = parts["u"].values
    assert np.abs(u).max() > 0.5 * U0  # the vortices are there
    assert np.abs(parts["w"].values).max() <= 1e-12 * U0
    for field, scale in (("u", U0), ("v", U0), ("rho", U0 / 50.0), ("p", U0 * 50.0),
                         ("x", 2 * np.pi), ("y", 2 * np.pi), ("e_gradgamma", U0**2)):
        a = columns(parts, field)
        spread = np.abs(a - a[..., :1]).max()
        assert spread <= 1e-12 * scale, (field, spread / scale)
    # the particles stay on their planes z = (k + 1/2) dz
    dz = 2 * np.pi / NX
    z = columns(parts, "z")
    planes = (np.arange(NZ) + 0.5) * dz
    assert np.abs(z - planes).max() <= 1e-12 * dz
    # and the flow moved: not the initial state recorded three times
    assert np.abs(u[-1] - u[0]).max() > 1e-6


@pytest.mark.parametrize("name", ["euler", "heun", "rk4", "midpoint"])
def test_energy_balance_closes_in_3d(schemes, name):
    """Eq. 38 to round-off: P_k^{n*} + P_c^{n*} - P_mu - P_Dt (k = 2, no gravity) = 0."""
    series = schemes[name][1]
    terms = [series[n].values[1:] for n in ("P_k_nstar", "P_c_nstar", "P_mu", "P_Dt")]
    scale = np.sum(np.abs(terms), axis=0)
    assert np.all(scale > 0)
    err = series["balance_error"].values[1:]
    assert np.all(np.abs(err) <= 1e-10 * scale), np.abs(err) / scale
    for key in ("R_dt", "R_gradgamma", "R_dt_star", "R_gradgamma_star", "E_mu"):
        assert np.all(np.isfinite(series[key].values[1:])), key
    assert series["E_mu"].values[-1] > 0  # the viscosity dissipates


def test_energy_exact_midpoint_conserves_in_3d(schemes):
    series = schemes["energy_exact"][1]
    e = series["E_k"].values + series["E_c"].values + series["E_mu"].values
    assert np.abs(e - e[0]).max() <= 1e-9 * series["E_k"].values[0]


def test_perturbed_3d_conserves_momentum(tmp_path):
    """A perturbed extruded lattice is genuinely 3-D (w != 0): sum m u stays at round-off."""
    res, series, parts = extruded(tmp_path, "heun", {**SMALL, "perturbation": 0.2})
    m = parts["m"].values
    vel = np.stack([parts[c].values for c in "uvw"], axis=-1)
    assert np.abs(parts["w"].values[-1]).max() > 1e-4  # no longer z-uniform
    for c, side in (("x", 2 * np.pi), ("y", 2 * np.pi), ("z", NZ * 2 * np.pi / NX)):
        assert np.all((parts[c].values >= 0.0) & (parts[c].values < side)), c
    mom = np.einsum("tp,tpc->tc", m, vel)
    scale = np.einsum("tp,tpc->t", m, np.abs(vel)).max()
    assert np.abs(mom - mom[0]).max() <= 1e-13 * scale, np.abs(mom - mom[0]).max() / scale


def test_writers_record_positions_inside_the_periodic_box():
    """The state keeps r as integrated from the step's start (the search wraps only for its
    evaluations), so a particle that crossed a periodic side is outside the box there; the
    writers record it inside, on the periodic axes only, and leave r alone (the same array,
    bit for bit) when nothing is outside."""
    box = Box(np.array([-np.pi, 0.0, -1.0]), np.array([np.pi, 1.0, 1.0]),
              np.array([True, False, True]))
    r = np.array([[5.0, 3.0, 0.5], [-4.0, -2.0, -1.5], [0.1, 0.2, 0.3]])
    out = wrapped_positions(r, box)
    np.testing.assert_allclose(out[:, 0], [5.0 - 2 * np.pi, -4.0 + 2 * np.pi, 0.1], rtol=1e-15)
    np.testing.assert_array_equal(out[:, 1], r[:, 1])  # the open axis as it is
    np.testing.assert_allclose(out[:, 2], [0.5, 0.5, 0.3], rtol=1e-15)
    assert r[0, 0] == 5.0  # the state's array is not touched
    inside = r[2:].copy()
    assert wrapped_positions(inside, box) is inside


def test_3d_resume_repeats_the_run(tmp_path):
    full = tmp_path / "full"
    run(PIPELINES / "tgv_extruded.toml", SMALL, out_dir=full, quiet=True)
    times = load_nc(full / "series.nc")["time"].values  # t of steps 0..6, as the run has them
    part = tmp_path / "part"
    run(PIPELINES / "tgv_extruded.toml", {**SMALL, "steps": 0, "t_end": float(times[3])},
        out_dir=part, quiet=True)
    with h5py.File(part / "checkpoint.h5") as f:
        assert int(f.attrs["ndim"]) == 3 and f["fields/r"].shape[1] == 3
    resume(part, {"t_end": float(times[-1])}, quiet=True)
    a, b = load_nc(full / "particles.nc"), load_nc(part / "particles.nc")
    assert a.sizes["time"] == b.sizes["time"] == 3
    for name in ("x", "y", "z", "u", "v", "w", "rho", "p", "e_gradgamma"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    sa, sb = load_nc(full / "series.nc"), load_nc(part / "series.nc")
    np.testing.assert_array_equal(sa["E_k"].values, sb["E_k"].values)


def test_netcdf_and_vtkhdf_hold_3d(tmp_path):
    out = tmp_path / "out"
    run(PIPELINES / "tgv_extruded.toml", {**SMALL, "steps": 2, "output_every": 1}, out_dir=out,
        quiet=True, modifiers=["pipesph:modifiers/paraview.toml"])
    ds = load_nc(out / "particles.nc")
    for name, units, axis in (("x", "m", "X"), ("y", "m", "Y"), ("z", "m", "Z")):
        assert ds[name].attrs["units"] == units and ds[name].attrs["axis"] == axis
        assert ds[name].dims == ("time", "particle")
    assert ds["w"].attrs["units"] == "m s-1"
    assert ds["w"].attrs["long_name"] == "velocity, z component"
    assert ds["z"].attrs["long_name"] == "particle position, z component"
    assert {"x", "y", "z", "u", "v", "w", "rho", "p", "m", "kind", "id"} <= set(ds.variables)
    with h5py.File(out / "particles.vtkhdf") as f:
        points = f["VTKHDF/Points"][: ds.sizes["particle"]]
        assert points.shape[1] == 3
        np.testing.assert_array_equal(points[:, 2], ds["z"].values[0])
        assert "kind" in f["VTKHDF/PointData"]
    # the report draws 3-D snapshots as a slice: exactly one lattice plane of the extruded
    # lattice, the same particles at every time (w = 0), and says so
    keep, note = _slice_3d(ds)
    assert np.all(keep.sum(axis=1) == NX * NX) and np.all(keep == keep[:1])
    assert "slice" in note and "not a projection" in note


def test_taylor_green_3d_conserves_momentum(tmp_path):
    """The 3-D vortex's case with Heun (the shipped tgv_3d.toml adds particle shifting,
    which moves positions only; left out here, so the run shares the fused loop above)."""
    path = tmp_path / "tgv_3d_heun.toml"
    path.write_text('[pipeline]\nextend = ["pipesph:cases/tgv_3d.toml", '
                    '"pipesph:schemes/heun.toml"]\n')
    out = tmp_path / "out"
    res = run(path, {"nx": 10, "steps": 4, "output_every": 2, "t_end": 20.0}, out_dir=out,
              quiet=True)
    assert res.steps == 4
    parts = load_nc(out / "particles.nc")
    r0 = np.stack([parts[c].values[0] for c in "xyz"], axis=1)
    np.testing.assert_allclose(np.stack([parts[c].values[0] for c in "uvw"], axis=1),
                               taylor_green_3d_velocity(r0, 1.0, 1.0), atol=1e-15)
    m = parts["m"].values
    vel = np.stack([parts[c].values for c in "uvw"], axis=-1)
    mom = np.einsum("tp,tpc->tc", m, vel)
    scale = np.einsum("tp,tpc->t", m, np.abs(vel)).max()
    assert np.abs(mom - mom[0]).max() <= 1e-13 * scale
    # the report's dissipation figure: E_k per unit volume is 1/8 at t = 0 (V0 = rho0 = 1)
    t, ek, ec, _, rate, mu = tgv3d_dissipation(load_run(out))
    assert ek[0] == pytest.approx(0.125, rel=1e-12) and len(rate) >= 1
    assert np.all(np.isfinite(ec))
    assert np.all(mu[1:] > 0)  # the viscous term dissipates
    figures = {p.name for p in make_report([out], tmp_path / "figs")}
    assert {"tgv3d_dissipation.png", "snapshot_out.png", "energy.png"} <= figures


@pytest.mark.parametrize("args, fragment", [
    (["check", str(PIPELINES / "euler.toml"), "--set", "ndim=3"],
     "tool 'setup.case': case.jets is 2-D: expected ndim = 2"),
    (["check", str(PIPELINES / "tgv_3d.toml"), "--set", "ndim=2"],
     "case.taylor_green_3d is 3-D: expected ndim = 3"),
    (["check", str(PIPELINES / "tgv_extruded.toml"), "--set", "gravity=[0.0, -1.0]"],
     "key 'gravity': expected 3 components, got 2"),
])
def test_bad_3d_input_exits_2_with_one_line(capsys, args, fragment):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1, err
    assert "Traceback" not in err


@pytest.mark.parametrize("name", ["hydrostatic_tank_3d", "dam_break_3d", "tgv_3d",
                                  "tgv_extruded"])
def test_3d_pipelines_validate(name):
    """The shipped 3-D pipelines build in 3-D (the walls plugin's cases extruded; their runs
    and results: docs/three_d.md)."""
    pipeline = load(PIPELINES / f"{name}.toml")
    assert pipeline.context.ndim == 3
    case = next(t for t in pipeline.walk() if t.id == "setup.case")
    box, dx = case.geometry()
    assert box.lo.shape == (3,) and dx > 0


@pytest.mark.tool("case.taylor_green")
def test_a_sweep_runs_3d_points(tmp_path):
    """`pipesph sweep` over a 3-D pipeline: two points of the extruded vortex, each a 3-D
    run (z and w in its particles.nc, w at round-off), the summary over the axis."""
    from pipesph.sweep import open_sweep, run_sweep

    sweep = tmp_path / "extruded.toml"
    sweep.write_text('[sweep]\npipeline = "pipesph:tgv_extruded.toml"\nthreads = 1\n[set]\n'
                     f'nx = {NX}\nnz = {NZ}\nh_over_dx = 1.5\nsteps = 2\nt_end = 1.0\n'
                     'output_every = 2\n[axes]\ncourant = [0.25, 0.5]\n')
    outcome = run_sweep(sweep, tmp_path / "out")
    assert outcome.exit_status == 0 and outcome.counts["ok"] == 2, outcome
    ds = open_sweep(tmp_path / "out")
    assert list(ds["courant"].values) == [0.25, 0.5] and (ds["status"].values == "ok").all()
    for co in (0.25, 0.5):
        folder = tmp_path / "out" / "points" / str(ds.sel(courant=co)["point"].values)
        parts = load_nc(folder / "particles.nc")
        assert parts.sizes["particle"] == NX * NX * NZ and "z" in parts and "w" in parts
        assert np.abs(parts["w"].values).max() <= 1e-12
        assert np.abs(parts["u"].values[-1] - parts["u"].values[0]).max() > 0.0
