"""pipesph sweep: parameter sweeps on dask.distributed (tiny runs: nx = 12, a few steps).

One 2 x 2 sweep runs on the default LocalCluster (the baseline); the same sweep runs again on
a scheduler and worker this file starts on localhost, and killed midway then rerun; both must
equal the baseline. A diverging point is recorded; bad sweep files exit 2 with one line.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipesph.cli import main as cli_main
from pipesph.engine.errors import PipelineError
from pipesph.sweep import open_sweep, read_sweep, run_sweep

SWEEP = """
[sweep]
pipeline = "pipesph:implicit_midpoint.toml"
threads = 1                # the same arithmetic on any cluster: results compare bit for bit
[set]
nx = 12
t_end = 0.02
checkpoint_every = 2
output_every = 5
[axes]
courant = [0.25, 0.5]
solver = ["bell", "anderson"]
"""
SUMMARY_FROM_SERIES = {"max_abs_dE_total_star": ("dE_total_star", "max_abs"),
                       "max_R_dt_star": ("R_dt_star", "max_abs"),
                       "max_R_gradgamma_star": ("R_gradgamma_star", "max_abs"),
                       "n_evals_total": ("n_evals", "sum"), "steps": ("step", "last")}
OUTPUT_FILES = ("status.json", "series.nc", "particles.nc", "checkpoint.h5",
                "pipeline.resolved.toml")


def _values(series, name) -> np.ndarray:
    """A series variable as floats, NaN where missing (as the sweep reads it)."""
    from pipesph.sweep.summary import as_float

    return as_float(series[name].values, series[name].attrs)


def _time(series) -> str:
    return "t" if "t" in series.coords else "time"


def _summaries_equal(a: xr.Dataset, b: xr.Dataset) -> None:
    """Every summary but the wall time identical."""
    assert a.sizes == b.sizes
    for name in a.data_vars:
        if name == "wall_s":
            continue
        if a[name].dtype.kind in "fc":
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
        else:
            assert (a[name].values == b[name].values).all(), name


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweepfile") / "tiny.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def baseline(sweep_file, tmp_path_factory):
    """The 2 x 2 sweep on the default LocalCluster."""
    out = tmp_path_factory.mktemp("baseline")
    outcome = run_sweep(sweep_file, out)
    assert outcome.exit_status == 0 and outcome.counts["ok"] == 4, outcome
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    """Stop a process started in its own session, and everything it started."""
    if proc.poll() is None:
        with _suppress():
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            with _suppress():
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    with _suppress():  # children left behind (a worker whose nanny died first)
        os.killpg(proc.pid, signal.SIGKILL)


class _suppress:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return exc[0] is not None and issubclass(exc[0], (ProcessLookupError, PermissionError))


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """`dask scheduler` and one `dask worker` on localhost, torn down afterwards."""
    from distributed import Client

    bindir = Path(sys.executable).parent
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path_factory.mktemp("dask")
    procs = []
    try:
        procs.append(subprocess.Popen(
            [str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard"], stdout=open(logs / "scheduler.log", "w"),
            stderr=subprocess.STDOUT, start_new_session=True))
        procs.append(subprocess.Popen(
            [str(bindir / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1",
             "--no-dashboard", "--memory-limit", "0"], stdout=open(logs / "worker.log", "w"),
            stderr=subprocess.STDOUT, start_new_session=True))
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for proc in reversed(procs):
            _stop(proc)


# --- running ---------------------------------------------------------------------------------

def test_local_cluster_sweep_matches_points_series(baseline):
    ds = open_sweep(baseline)
    assert ds["max_abs_dE_total_star"].dims == ("courant", "solver")
    assert list(ds["courant"].values) == [0.25, 0.5]
    assert list(ds["solver"].values) == ["bell", "anderson"]
    assert (ds["status"].values == "ok").all()
    assert (ds["run_status"].values == "finished").all()   # each point's own run.json
    for name in ("max_abs_dE_total_star", "n_evals_total", "evals_per_unit_time", "wall_s",
                 "steps", "max_R_dt_star", "max_R_gradgamma_star"):
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"], name
    for co in (0.25, 0.5):
        for solver in ("bell", "anderson"):
            point = ds.sel(courant=co, solver=solver)
            folder = baseline / "points" / str(point["point"].values)
            assert folder.name == f"courant={co},solver={solver}"
            for f in ("pipeline.resolved.toml", "series.nc", "particles.nc"):
                assert (folder / f).exists(), f
            with xr.open_dataset(folder / "series.nc") as series:
                for name, (var, how) in SUMMARY_FROM_SERIES.items():
                    v = _values(series, var)
                    expected = {"max_abs": np.nanmax(np.abs(v)), "sum": np.nansum(v),
                                "last": v[-1]}[how]
                    assert float(point[name]) == float(expected), (name, co, solver)
                t = float(series[_time(series)].values[-1])
                assert float(point["evals_per_unit_time"]) == pytest.approx(
                    float(np.nansum(_values(series, "n_evals"))) / (t * 100.0 / 1.0))
    # anderson and bell do differ, and a smaller Co means more steps
    assert float(ds["steps"].sel(courant=0.25, solver="bell")) > \
        float(ds["steps"].sel(courant=0.5, solver="bell"))
    summary, series = open_sweep(baseline, series=True)
    assert series["E_total"].dims == ("courant", "solver", _time(series))
    one = series["E_total"].sel(courant=0.5, solver="bell").dropna(_time(series))
    with xr.open_dataset(baseline / "points" / "courant=0.5,solver=bell" / "series.nc") as s:
        np.testing.assert_array_equal(one.values, s["E_total"].values)


def test_report_draws_drift_and_cost_figures(baseline, tmp_path):
    from pipesph.sweep.report import make_sweep_report

    written = make_sweep_report(baseline, tmp_path)
    assert sorted(p.name for p in written) == [f"{baseline.name}_cost_vs_error.png",
                                               f"{baseline.name}_drift_vs_courant.png"]
    assert all(p.stat().st_size > 10_000 for p in written)


def test_same_sweep_on_an_existing_scheduler(sweep_file, baseline, scheduler, tmp_path):
    outcome = run_sweep(sweep_file, tmp_path, scheduler=scheduler)
    assert outcome.counts["ok"] == 4
    assert "scheduler" in outcome.where
    _summaries_equal(open_sweep(tmp_path), open_sweep(baseline))


def _statuses(out: Path) -> dict:
    found = {}
    for path in (out / "points").glob("*/status.json"):
        try:
            found[path.parent.name] = json.loads(path.read_text())["status"]
        except (OSError, ValueError):
            pass
    return found


def test_killed_sweep_resumes_without_rerunning_finished_points(sweep_file, baseline, scheduler,
                                                               tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "pipesph.cli", "sweep", str(sweep_file),
                             "--out", str(out), "--workers", "1", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    caught = False
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            states = _statuses(out)
            running = [n for n, s in states.items() if s == "running"
                       and (out / "points" / n / "checkpoint.h5").exists()]
            if "ok" in states.values() and running:
                os.killpg(proc.pid, signal.SIGKILL)   # the client and its workers, at once
                caught = True
                break
            time.sleep(0.01)
    finally:
        _stop(proc)
    assert caught, f"the sweep ended before it could be killed midway: {proc.stderr.read()}"
    states = _statuses(out)
    finished = [n for n, s in states.items() if s == "ok"]
    killed = [n for n, s in states.items() if s == "running"]
    assert finished and killed and len(finished) < 4
    mtimes = {n: {f: (out / "points" / n / f).stat().st_mtime_ns for f in OUTPUT_FILES}
              for n in finished}

    outcome = run_sweep(sweep_file, out, scheduler=scheduler)
    assert outcome.skipped == len(finished)
    assert outcome.counts["ok"] == 4
    for n in finished:
        assert {f: (out / "points" / n / f).stat().st_mtime_ns for f in OUTPUT_FILES} == \
            mtimes[n], n
    for n in killed:
        status = json.loads((out / "points" / n / "status.json").read_text())
        assert status["resumed"] and status["attempt"] == 2, status
        with xr.open_dataset(out / "points" / n / "series.nc") as a, \
                xr.open_dataset(baseline / "points" / n / "series.nc") as b:
            np.testing.assert_array_equal(a["E_total"].values, b["E_total"].values)
    _summaries_equal(open_sweep(out), open_sweep(baseline))
    # a third run has nothing left to do
    again = run_sweep(sweep_file, out, scheduler=scheduler)
    assert again.skipped == 4 and again.ran == 0


def test_diverging_point_is_recorded_and_the_others_finish(write, scheduler, tmp_path):
    path = write("diverge.toml", """
[sweep]
pipeline = "pipesph:euler.toml"
[set]
nx = 12
t_end = 0.01
[axes]
courant = [0.5, 5.0]       # Co = 5: one step of 8.3e-3 s, the energy check stops it
""")
    outcome = run_sweep(path, tmp_path / "out", scheduler=scheduler)
    assert outcome.exit_status == 0
    assert outcome.counts == {"ok": 1, "diverged": 1, "failed": 0, "invalid": 0}
    ds = open_sweep(tmp_path / "out")
    assert str(ds["status"].sel(courant=0.5).values) == "ok"
    assert str(ds["status"].sel(courant=5.0).values) == "diverged"
    assert list(ds["run_status"].values) == ["finished", "diverged"]
    assert "unstable" in str(ds["message"].sel(courant=5.0).values)
    assert float(ds["steps"].sel(courant=0.5)) > 0
    # a rerun does not repeat the diverged point (it is a result)
    assert run_sweep(path, tmp_path / "out", scheduler=scheduler).skipped == 2


# --- checking --------------------------------------------------------------------------------

BASE = """
[sweep]
pipeline = "pipesph:implicit_midpoint.toml"
[set]
nx = 12
"""


@pytest.mark.parametrize("body, key, value", [
    ("[axes]\ncourant = [0.1, 0.5]\nspeed = [1.0, 2.0]\n", "axes.speed", "1.0"),
    ("[axes]\ncourant = [0.1, 'fast']\n", "axes.courant", "'fast'"),
    ("[axes]\niterations = [10, 2.5]\n", "axes.iterations", "2.5"),
    ("[axes]\ncourant = []\n", "axes.courant", "empty axis"),
    ("[zip]\niterations = [10, 30]\ntolerance = [1e-4]\n", "zip.tolerance", "1 value,"),
    ("[axes]\nsolver = ['bell', 'newton']\n", "axes.solver", "'newton'"),
])
def test_bad_sweep_file_exits_2_naming_file_axis_and_value(write, capsys, body, key, value):
    path = write("bad.toml", BASE + body)
    assert cli_main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(path) in err and f"key '{key}'" in err and value in err, err


@pytest.mark.parametrize("body, first, second", [
    ("[axes]\ncourant = [0.1, 0.5]\n[zip]\ncourant = [0.2, 0.3]\nt_end = [0.01, 0.02]\n",
     "axes.courant", "zip.courant"),
    ("[zip.a]\ncourant = [0.1, 0.5]\nt_end = [0.01, 0.02]\n"
     "[zip.b]\ncourant = [0.2, 0.3]\nnx = [12, 16]\n", "zip.a.courant", "zip.b.courant"),
    ("[axes]\ncourant = [0.1, 0.5]\n[[zip.c]]\nt_end = 0.01\n[[zip.c]]\ncourant = 0.2\n",
     "axes.courant", "zip.c[1].courant"),
])
def test_a_key_on_two_axes_is_an_error_naming_both(write, body, first, second):
    path = write("twice.toml", BASE.replace("nx = 12\n", "") + body)
    with pytest.raises(PipelineError) as caught:
        read_sweep(path, check=False)
    exc = caught.value
    assert exc.file == str(path) and exc.key == second
    assert f"'{first}' and '{second}'" in exc.detail and "one axis only" in exc.detail, exc


def test_a_two_value_axis_makes_two_points(write):
    sweep = read_sweep(write("two.toml", BASE + "[axes]\ncourant = [0.1, 0.5]\n"))
    assert [p.name for p in sweep.points] == ["courant=0.1", "courant=0.5"]
    assert [p.overrides for p in sweep.points] == [{"nx": 12, "courant": 0.1},
                                                   {"nx": 12, "courant": 0.5}]
    assert sweep.coords["courant"][:2] == ("courant", [0.1, 0.5])


def test_dry_run_lists_points_of_product_and_zip(write, capsys):
    path = write("s.toml", """
[sweep]
[set]
nx = 12
[axes]
pipeline = ["pipesph:heun.toml", "pipesph:implicit_midpoint.toml"]
[zip.inner]
courant = [0.5, 1.0]
t_end = [0.01, 0.02]
""")
    assert cli_main(["sweep", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 points (pipeline 2 x inner 2)" in out
    assert "pipeline=implicit_midpoint,courant=1.0,t_end=0.02" in out
    sweep = read_sweep(path)
    assert sweep.coords["courant"][0] == "inner" and sweep.coords["pipeline"][0] == "pipeline"
    assert sweep.coords["courant"][2]["units"] == "1"


def test_configurations_keep_the_pipelines_own_values(write):
    path = write("c.toml", """
[sweep]
pipeline = "pipesph:implicit_midpoint.toml"
[set]
nx = 12
[[zip.config]]
label = "Euler"
pipeline = "pipesph:euler.toml"
courant = 0.1
[[zip.config]]
label = "bell M=30"
iterations = 30
""")
    sweep = read_sweep(path)
    assert [p.name for p in sweep.points] == ["config=Euler", "config=bell_M=30"]
    assert sweep.coords["courant"][1] == [0.1, 0.5]   # the midpoint's own Co
    assert np.isnan(sweep.coords["iterations"][1][0])  # Euler has no M
    assert sweep.coords["pipeline"][1] == ["pipesph:euler.toml", "pipesph:implicit_midpoint.toml"]


def test_changed_fixed_settings_refuse_the_old_folder(sweep_file, baseline):
    with pytest.raises(PipelineError, match="other settings"):
        run_sweep(sweep_file, baseline, overrides={"nx": 13})
