"""The outputs people use: the ParaView file (VTKHDF, read back with VTK's own reader),
NetCDF files that follow the CF conventions, and the report's figures.

Runs are tiny (the jets at nx = 8, the Taylor-Green vortex at nx = 16, a handful of steps).
"""
from __future__ import annotations

import random
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from cli_processes import kill_writer_child

from pipesph.api import load, resume, run
from pipesph.io.vtkhdf import VtkHdfWriter, read_steps

ROOT = Path(__file__).resolve().parents[1]
PIPELINES = ROOT / "pipelines"
PARAVIEW = "pipesph:modifiers/paraview.toml"
#: implicit midpoint (it has the boolean inner_converged), jets, nx = 8: dt = 1.25e-3
JETS = {"nx": 8, "t_end": 0.0125, "output_every": 2, "checkpoint_every": 4}
DT = 1.25e-3

def _vtk():
    vtk = pytest.importorskip("vtk", minversion="9.3")
    vtk.vtkObject.GlobalWarningDisplayOff()
    return vtk


def read_vtkhdf(path):
    """Every step of a VTKHDF file as VTK's own reader gives it:
    ``[(time, points (n, 3), {array: values}, number of vertex cells)]``."""
    vtk = _vtk()
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    n = reader.GetNumberOfSteps()
    times = reader.GetOutputInformation(0).Get(
        vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    out = []
    for s in range(n):
        reader.SetStep(s)
        reader.Update()
        poly = reader.GetOutput()
        assert poly.IsA("vtkPolyData")
        data = poly.GetPointData()
        arrays = {data.GetArrayName(k): vtk_to_numpy(data.GetArray(k)).copy()
                  for k in range(data.GetNumberOfArrays())}
        out.append((times[s] if times else None,
                    vtk_to_numpy(poly.GetPoints().GetData()).copy(), arrays,
                    poly.GetVerts().GetNumberOfCells()))
    return out


def assert_vtkhdf_equals_particles_nc(folder: Path):
    steps = read_vtkhdf(folder / "particles.vtkhdf")
    with xr.open_dataset(folder / "particles.nc") as ds:
        p = ds.load()
    assert len(steps) == p.sizes["time"] >= 2
    n = p.sizes["particle"]
    for k, (t, points, arrays, cells) in enumerate(steps):
        snap = p.isel(time=k)
        assert t == float(snap["time"])
        assert points.shape == (n, 3) and cells == n
        np.testing.assert_array_equal(points[:, 0], snap["x"].values)
        np.testing.assert_array_equal(points[:, 1], snap["y"].values)
        np.testing.assert_array_equal(points[:, 2], 0.0)
        assert set(arrays) == {"u", "rho", "p", "m", "e_gradgamma", "id", "kind"}
        np.testing.assert_array_equal(arrays["u"][:, 0], snap["u"].values)
        np.testing.assert_array_equal(arrays["u"][:, 1], snap["v"].values)
        np.testing.assert_array_equal(arrays["u"][:, 2], 0.0)
        for name in ("rho", "p", "m", "e_gradgamma", "id"):
            np.testing.assert_array_equal(arrays[name], snap[name].values, err_msg=name)
    return steps


@pytest.fixture(scope="module")
def jets_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("outputs") / "midpoint"
    return run(PIPELINES / "implicit_midpoint.toml", JETS, out_dir=out,
               modifiers=[PARAVIEW])


# ---------------------------------------------------------------------------- ParaView


def test_vtkhdf_holds_particles_nc_step_by_step(jets_run):
    """VTK's reader sees every snapshot of particles.nc: times, points, every field, id."""
    steps = assert_vtkhdf_equals_particles_nc(jets_run.out_dir)
    assert [round(t / DT) for t, *_ in steps] == [0, 2, 4, 6, 8, 10]
    np.testing.assert_array_equal(steps[0][2]["id"], np.arange(len(steps[0][1])))


def test_paraview_modifier_inserts_the_writer_after_the_snapshots():
    for pipeline in ("implicit_midpoint.toml", "tgv_heun.toml"):
        p = load(PIPELINES / pipeline, {"output_every": 7}, modifiers=[PARAVIEW])
        loop = next(t for t in p.walk() if t.id == "time")
        ids = [t.id for t in loop.body]     # ids are paths: time.snapshots, ...
        assert ids[ids.index("time.snapshots") + 1] == "time.paraview", ids
        writer = loop.body[ids.index("time.paraview")]
        assert writer.name == "output.vtkhdf" and writer.every == 7 and writer.reads_all


def test_vtkhdf_resume_drops_the_steps_after_the_checkpoint(tmp_path):
    """A folder whose files run past its checkpoint (a killed run): resuming drops the later
    steps of particles.vtkhdf and rewrites them, as for the NetCDF files."""
    ref = run(PIPELINES / "implicit_midpoint.toml", JETS, out_dir=tmp_path / "ref",
              modifiers=[PARAVIEW]).out_dir
    early = run(PIPELINES / "implicit_midpoint.toml", {**JETS, "t_end": 4 * DT},
                out_dir=tmp_path / "early", modifiers=[PARAVIEW]).out_dir
    killed = tmp_path / "killed"
    shutil.copytree(ref, killed)
    shutil.copy(early / "checkpoint.h5", killed / "checkpoint.h5")   # the state at step 4
    times, _ = read_steps(killed / "particles.vtkhdf")
    assert len(times) == 6
    resume(killed)
    mine = assert_vtkhdf_equals_particles_nc(killed)
    theirs = read_vtkhdf(ref / "particles.vtkhdf")
    assert len(mine) == len(theirs) == 6
    for (t1, p1, a1, _), (t2, p2, a2, _) in zip(mine, theirs):
        assert t1 == t2
        np.testing.assert_array_equal(p1, p2)
        for name in a2:
            np.testing.assert_array_equal(a1[name], a2[name], err_msg=name)


def test_vtkhdf_writer_grows_reopens_and_drops(tmp_path):
    path = tmp_path / "p.vtkhdf"
    n = 5
    arrays = {"rho": {}, "u": {"components": 3}, "id": {"dtype": "int64", "static": True}}
    with VtkHdfWriter(path, n, arrays, {"title": "x", "flag": True}, capacity=2,
                      static_values={"id": np.arange(n) * 3}) as w:
        for s in range(9):   # room doubles at 2, 4, 8 steps
            w.append(0.1 * s, np.c_[np.arange(n) + s, np.zeros(n)],
                     {"rho": np.full(n, s), "u": np.c_[np.full(n, s), -np.full(n, s)]})
        assert w.n_steps == 9 and w.capacity == 16
    with VtkHdfWriter.open_existing(path, after_time=0.45) as w:
        assert w.n_steps == 5
        w.append(0.5, np.zeros((n, 2)), {"rho": np.full(n, -1.0), "u": np.zeros((n, 2))})
    steps = read_vtkhdf(path)
    assert [round(t, 10) for t, *_ in steps] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    for s, (_, points, a, _) in enumerate(steps[:5]):
        np.testing.assert_array_equal(points[:, 0], np.arange(n) + s)
        np.testing.assert_array_equal(a["rho"], s)
        np.testing.assert_array_equal(a["u"], np.c_[np.full(n, s), -np.full(n, s), np.zeros(n)])
        np.testing.assert_array_equal(a["id"], np.arange(n) * 3)
    np.testing.assert_array_equal(steps[5][2]["rho"], -1.0)
    with pytest.raises(KeyError, match="missing"):
        VtkHdfWriter.open_existing(path).append(0.6, np.zeros((n, 2)), {"rho": np.zeros(n)})
    with VtkHdfWriter.open_existing(path, after_time=-1.0) as w:   # nothing left
        assert w.n_steps == 0 and not path.exists()
        w.append(1.0, np.zeros((n, 2)), {"rho": np.ones(n), "u": np.zeros((n, 3))})
    assert len(read_vtkhdf(path)) == 1


def test_vtkhdf_commit_changes_one_byte(tmp_path):
    """Appending a step: the rows, then the hidden copy of Steps, then the link; the link is
    the only change a reader sees, and it is one byte of the file (no kill can split it)."""
    path = tmp_path / "c.vtkhdf"
    n = 10
    w = VtkHdfWriter(path, n, {"rho": {}}, {}, capacity=32)
    flushes = []
    flush = w._flush

    def record():
        flush()
        flushes.append(path.read_bytes())

    w._flush = record
    for s in range(12):
        w.append(0.1 * s, np.zeros((n, 2)), {"rho": np.full(n, s)})
    w.close()
    assert len(flushes) == 3 * 11 and len({len(b) for b in flushes}) == 1   # no growth
    for k in range(11):
        before = np.frombuffer(flushes[3 * k + 1], np.uint8)
        after = np.frombuffer(flushes[3 * k + 2], np.uint8)
        assert np.count_nonzero(before != after) == 1


VTKHDF_CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from pipesph.io.vtkhdf import VtkHdfWriter

    path, n, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    arrays = {"rho": {}, "u": {"components": 3}, "id": {"dtype": "int64", "static": True}}
    if mode == "resume":
        w = VtkHdfWriter.open_existing(path)
    else:
        w = VtkHdfWriter(path, n, arrays, {}, static_values={"id": np.arange(n)}, capacity=2)
    i = w.n_steps
    base = np.arange(n, dtype=np.float64)
    while True:
        w.append(0.5 * i, np.c_[base * 1e-3 + i, base],
                 {"rho": base + i, "u": np.c_[base, np.full(n, i)]})
        i += 1
        print(i, flush=True)
""")
VTKHDF_CHECK = textwrap.dedent("""
    import sys
    import numpy as np
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    vtk.vtkObject.GlobalWarningDisplayOff()
    path, n = sys.argv[1], int(sys.argv[2])
    r = vtk.vtkHDFReader()
    r.SetFileName(path)
    r.UpdateInformation()
    m = r.GetNumberOfSteps()
    times = r.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    base = np.arange(n, dtype=np.float64)
    for s in range(m):
        assert (times[s] if m > 1 else 0.0) == 0.5 * s, (s, times)
        r.SetStep(s)
        r.Update()
        o = r.GetOutput()
        p = vtk_to_numpy(o.GetPoints().GetData())
        assert np.array_equal(p[:, 0], base * 1e-3 + s) and np.array_equal(p[:, 1], base)
        d = o.GetPointData()
        assert np.array_equal(vtk_to_numpy(d.GetArray("rho")), base + s)
        assert np.array_equal(vtk_to_numpy(d.GetArray("u"))[:, 1], np.full(n, s))
        assert np.array_equal(vtk_to_numpy(d.GetArray("id")), np.arange(n))
    print(m)
""")


def _kill_after(path: Path, n: int, mode: str, records: int) -> int:
    script = path.parent / "vtkhdf_child.py"
    script.write_text(VTKHDF_CHILD)
    reported, rest = kill_writer_child([sys.executable, str(script), str(path), str(n), mode],
                                       records)
    return int(rest[-1]) if rest else reported


def _steps_vtk_reads(path: Path, n: int) -> int:
    """Steps VTK's reader finds, each checked value by value (in a separate process: a
    reader that crashed would not take the test with it)."""
    _vtk()
    script = path.parent / "vtkhdf_check.py"
    script.write_text(VTKHDF_CHECK)
    done = subprocess.run([sys.executable, str(script), str(path), str(n)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return int(done.stdout.split()[-1])


def test_vtkhdf_sigkill_then_resume_then_sigkill(tmp_path):
    """A writer killed at a random moment leaves a file VTK reads with every reported step;
    the reopened file continues, and survives a second kill."""
    path, n = tmp_path / "k.vtkhdf", 20_000
    first = _kill_after(path, n, "new", records=random.randint(3, 6))
    have = _steps_vtk_reads(path, n)
    assert have >= first
    second = _kill_after(path, n, "resume", records=have + random.randint(2, 5))
    assert _steps_vtk_reads(path, n) >= second


# ---------------------------------------------------------------------------- NetCDF / CF


def test_netcdf_files_follow_the_conventions(jets_run):
    out = jets_run.out_dir
    with xr.open_dataset(out / "series.nc") as s, xr.open_dataset(out / "particles.nc") as p:
        for ds in (s, p):
            # one time coordinate, named time; no 't'
            assert "t" not in ds.variables and "t" not in ds.dims
            assert ds["time"].attrs == {"units": "s", "long_name": "time",
                                        "standard_name": "time", "axis": "T"}
            # global attributes
            assert ds.attrs["Conventions"] == "CF-1.10"
            for key in ("title", "history", "source", "references"):
                assert isinstance(ds.attrs[key], str) and ds.attrs[key], key
            assert "implicit_midpoint" in ds.attrs["title"]
            # "time: the command", the command as the run's provenance recorded it
            history = ds.attrs["history"]
            assert history.startswith(ds.attrs["pipeline"].split('created = "')[1][:19])
            assert "implicit_midpoint.toml" in history and ("nx=8" in history
                                                            or "'nx': 8" in history)
            assert ds.attrs["source"].startswith("pipesph ")
            # every pipeline parameter as its own attribute, typed
            assert ds.attrs["param_nx"] == 8 and isinstance(ds.attrs["param_nx"], np.integer)
            assert ds.attrs["param_courant"] == 0.5
            assert isinstance(ds.attrs["param_courant"], np.floating)
            assert ds.attrs["param_analysis"] == 1
            assert isinstance(ds.attrs["param_analysis"], np.integer)  # a boolean as 0/1
            assert ds.attrs["param_solver"] == "bell"
            assert ds.attrs["param_L"] == 1.0
            # units and long_name everywhere; standard_name only where CF has one (time)
            for name, var in ds.variables.items():
                assert isinstance(var.attrs.get("units"), str), name
                assert isinstance(var.attrs.get("long_name"), str) and var.attrs["long_name"]
                if name != "time":
                    assert "standard_name" not in var.attrs, name
            # integers as integers, with no _FillValue, and never NaN
            for name, var in ds.variables.items():
                if var.dtype.kind == "i":
                    assert "_FillValue" not in var.encoding, name
                elif var.dtype.kind == "f" and name != "time":
                    assert np.isnan(var.encoding["_FillValue"]), name
        for name in ("step", "n_evals", "inner_converged"):
            assert s[name].dtype == np.int32, name
        assert s["step"].values.tolist() == list(range(11))
        assert s["n_evals"].values.tolist() == [0] + [10] * 10   # bell M = 10, per step
        # a boolean: a CF flag, -1 (not computed) before the first step
        assert s["inner_converged"].attrs["flag_values"].tolist() == [-1, 0, 1]
        assert s["inner_converged"].attrs["flag_meanings"] == "none false true"
        assert s["inner_converged"].values.tolist() == [-1] + [0] * 10
        # particles.nc: per-component long names, the particle id and the step
        assert p["x"].attrs["long_name"] == "particle position, x component"
        assert p["y"].attrs["long_name"] == "particle position, y component"
        assert p["u"].attrs["long_name"] == "velocity, x component"
        assert p["v"].attrs["long_name"] == "velocity, y component"
        assert p["id"].dims == ("particle",) and p["id"].dtype == np.int32
        np.testing.assert_array_equal(p["id"].values, np.arange(p.sizes["particle"]))
        assert p["step"].dims == ("time",) and p["step"].values.tolist() == [0, 2, 4, 6, 8, 10]
        np.testing.assert_allclose(p["time"].values, DT * p["step"].values, rtol=1e-12)


# ---------------------------------------------------------------------------- figures


@pytest.fixture(scope="module")
def tgv_run(jets_run, tmp_path_factory):
    """A Taylor-Green run folder for the report: the jets run's files under a resolved
    pipeline whose case is the Taylor-Green vortex (what the report tells cases apart by),
    so the test compiles no second set of kernels."""
    import tomllib

    import tomli_w

    out = tmp_path_factory.mktemp("outputs") / "tgv"
    shutil.copytree(jets_run.out_dir, out)
    doc = tomllib.loads((out / "pipeline.resolved.toml").read_text())
    doc["pipeline"]["name"] = "tgv_heun"
    doc["provenance"]["overrides"] = {"nx": 16, "h_over_dx": 2.0}
    doc["blocks"]["case"][0]["tool"] = "case.taylor_green"
    doc["parameters"].update(U0=1.0, L=2 * np.pi, nu=2 * np.pi / 1000)
    (out / "pipeline.resolved.toml").write_text(tomli_w.dumps(doc))
    return out


def test_run_labels():
    from pipesph.report import run_label

    assert run_label("heun", {"courant": 0.1}) == "heun, Co = 0.1"
    assert run_label("implicit_midpoint", {"iterations": 30, "t_end": 2.0,
                                           "output_every": 5}) == "implicit_midpoint, M = 30"
    assert run_label("tgv_implicit_midpoint",
                     {"solver": "anderson", "tolerance": 1e-8},
                     ["pipesph:modifiers/energy_exact.toml"]) == \
        "tgv_implicit_midpoint + energy_exact, anderson, tol = 1e-08"
    assert run_label("heun", {"nx": 32, "courant": 0.1}, leave_out=["nx"]) == "heun, Co = 0.1"


def test_report_one_figure_set_per_case(jets_run, tgv_run, tmp_path, monkeypatch):
    """Jets and Taylor-Green folders in one report: figures per case, each on its case's
    time axis; every axis labelled with quantity and unit; |dE*| on a log axis; legends
    from the pipeline name and overrides; a snapshot strip at the times asked for."""
    from pipesph import report

    seen = {}
    save = report._save

    def keep(fig, path, tight=True):
        seen[Path(path).name] = [
            (ax.get_xlabel(), ax.get_ylabel(), ax.get_yscale(), ax.get_title(),
             [t.get_text() for t in (ax.get_legend().get_texts() if ax.get_legend() else [])],
             [t.get_text() for t in ax.get_yticklabels()])
            for ax in fig.axes if ax.get_label() != "<colorbar>"]
        seen[Path(path).name + ":title"] = fig._suptitle.get_text() if fig._suptitle else ""
        return save(fig, path, tight)

    monkeypatch.setattr(report, "_save", keep)
    written = report.make_report([jets_run.out_dir, tgv_run], tmp_path,
                                 times=[0.0, 0.5])
    names = sorted(p.name for p in written)
    assert names == sorted(["energy_jets.png", "residuals_jets.png", "energy_tgv.png",
                            "residuals_tgv.png", "tgv_decay_tgv.png", "snapshot_midpoint.png",
                            "snapshot_tgv.png", "spacing_jets.png", "spacing_tgv.png"])
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)
    for name, axes in ((n, a) for n, a in seen.items() if not n.endswith(":title")):
        if name.startswith("snapshot_"):   # a strip of panels sharing their axes: x under
            ncol = len(axes) // 2           # each column, y beside each row
            axes = [(axes[ncol + j][0], axes[i * ncol][1]) for i in range(2)
                    for j in range(ncol)]
        for xlabel, ylabel, *_ in axes:
            assert xlabel.endswith("]") and ylabel.endswith("]"), (name, xlabel, ylabel)
    jets_energy, tgv_energy = seen["energy_jets.png"], seen["energy_tgv.png"]
    assert {a[0] for a in jets_energy} == {"t c0 / L [-]"}
    assert {a[0] for a in tgv_energy} == {"t U0 / L [-]"}
    assert {a[0] for a in seen["tgv_decay_tgv.png"]} == {"t U0 / L [-]"}
    # signed, then |dE*| on a log axis, then the kinetic energy
    assert [a[2] for a in jets_energy] == ["linear", "log", "linear"]
    assert jets_energy[0][4] == ["implicit_midpoint, nx = 8"]
    assert tgv_energy[0][4] == ["tgv_heun, nx = 16, h/dx = 2"]
    assert "jets impact" in seen["energy_jets.png:title"]
    assert all(a[2] == "log" for a in seen["residuals_jets.png"])
    # clumping as a number: the closest pair over dx, one curve per run
    (spacing,) = seen["spacing_jets.png"]
    assert spacing[:2] == ("t c0 / L [-]", "min pair distance / dx [-]")
    assert spacing[4] == ["implicit_midpoint, nx = 8"]
    # readable log ticks: a few labels, as powers of ten or plain numbers
    for _, _, scale, _, _, ticks in jets_energy + seen["residuals_jets.png"]:
        if scale == "log":
            shown = [t for t in ticks if t]
            assert 1 <= len(shown) <= 12, ticks
    # the strip: pressure and e_gradgamma at t c0/L = 0 and 0.5 (snapshots every 0.25)
    strip = seen["snapshot_midpoint.png"]
    assert len(strip) == 4
    assert [a[3] for a in strip] == ["t c0 / L = 0", "t c0 / L = 0.5"] * 2
    assert {a[0] for a in strip[2:]} == {"x [m]"} and strip[0][1] == "y [m]"
    assert "implicit_midpoint, nx = 8" in seen["snapshot_midpoint.png:title"]
    assert "percentiles" in seen["snapshot_midpoint.png:title"]
    assert "t U0 / L" in seen["snapshot_tgv.png"][0][3]


def test_robust_colour_range_and_snapshot_choice():
    from pipesph.report import _pick_times

    assert _pick_times(np.array([0.0, 0.5, 1.0, 1.5, 2.0]), None) == [0, 1, 3, 4]
    assert _pick_times(np.array([0.0, 0.5, 1.0]), [0.4, 0.6, 2.0]) == [1, 2]
    assert _pick_times(np.array([0.0, 1.0]), None) == [0, 1]


def test_report_cli_times_flag(tmp_path, monkeypatch):
    """``pipesph report DIRS --times T...`` hands the times to the report."""
    from pipesph import cli, report

    calls = []
    monkeypatch.setattr(report, "make_report",
                        lambda dirs, out, times=None: calls.append((dirs, out, times)) or [])
    assert cli.main(["report", "a", "b", "--out", str(tmp_path), "--times", "0.1", "2"]) == 0
    assert calls == [(["a", "b"], str(tmp_path), [0.1, 2.0])]
    assert cli.main(["report", "a"]) == 0 and calls[-1][2] is None
