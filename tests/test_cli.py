"""The ``pipesph`` command through subprocess: exit codes, messages, outputs."""
from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest
import xarray as xr
from conftest import PIPELINES


def pipesph(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipesph.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_check_shipped_pipeline():
    res = pipesph("check", str(PIPELINES / "implicit_midpoint.toml"))
    assert res.returncode == 0, res.stderr
    assert "OK" in res.stdout


def test_check_toml_prints_resolved_toml():
    res = pipesph("check", str(PIPELINES / "euler.toml"), "--toml", "--set", "nx=24")
    assert res.returncode == 0, res.stderr
    doc = tomllib.loads(res.stdout)  # stdout is the file alone: the status line is on stderr
    assert "euler.toml: OK" in res.stderr
    assert doc["parameters"]["nx"] == 24
    assert "extend" not in doc["pipeline"] and "modifiers" not in doc["pipeline"]


def test_check_show_prints_tree_with_sources():
    res = pipesph("check", "pipesph:tgv_heun.toml", "--show",
                  "--with", "pipesph:modifiers/energy_exact.toml")
    assert res.returncode == 0, res.stderr
    rows = {line.split()[0]: line.split() for line in res.stdout.splitlines() if line.strip()}
    assert rows["case"][1:] == ["case.taylor_green", "pipesph:cases/tgv.toml"]
    assert rows["predictor"][1:] == ["heun.predictor", "pipesph:schemes/heun.toml"]
    assert rows["viscosity"][1:] == ["term.viscosity_morris", "pipesph:cases/tgv.toml"]
    assert rows["eos_discrete_gradient"][2] == "pipesph:modifiers/energy_exact.toml"
    assert "modifiers: pipesph:modifiers/energy_exact.toml" in res.stdout


@pytest.mark.parametrize("args, fragment", [
    (["check", "missing.toml"], "missing.toml: file does not exist"),
    (["check", str(PIPELINES / "euler.toml"), "--set", "nx=many"], "expected an integer"),
    (["check", str(PIPELINES / "euler.toml"), "--set", "courant=-1"], "expected a value > 0"),
    (["check", str(PIPELINES / "euler.toml"), "--set", "nq=3"], "did you mean 'nx'"),
    (["tools", "term.shepherd"], "did you mean 'term.shepard'"),
])
def test_bad_input_exits_2_without_traceback(args, fragment):
    res = pipesph(*args)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert fragment in res.stderr
    assert "Traceback" not in res.stderr


def test_debug_shows_traceback():
    res = pipesph("--debug", "check", "missing.toml")
    assert res.returncode == 2
    assert "Traceback" in res.stderr


def test_tools_lists_and_describes():
    res = pipesph("tools")
    assert res.returncode == 0
    assert "term.shepard_gradient" in res.stdout and "deltasph.diffusion" in res.stdout
    res = pipesph("tools", "midpoint.relax")
    assert res.returncode == 0
    assert "tolerance" in res.stdout and "reads" in res.stdout


def test_plugins_lists_versions():
    res = pipesph("plugins")
    assert res.returncode == 0
    assert "pipesph " in res.stdout and "deltasph" in res.stdout


def test_run_writes_outputs_and_provenance(tmp_path):
    out = tmp_path / "run"
    res = pipesph("run", str(PIPELINES / "heun.toml"), "--set", "nx=16", "--set",
                  "t_end=0.0025", "--set", "output_every=2", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    resolved = tomllib.loads((out / "pipeline.resolved.toml").read_text())
    assert resolved["parameters"]["nx"] == 16
    assert resolved["provenance"]["plugins"]["pipesph"]
    with xr.open_dataset(out / "series.nc") as ds:
        time = "time" if "time" in ds.sizes else "t"  # the coordinate's name before 0.2: t
        assert ds.sizes[time] == 5  # initial record + 4 steps (dx = 0.125, dt = 6.25e-4)
        for name in ("E_k", "E_c", "E_total", "R_dt", "R_gradgamma_star", "dt", "n_evals"):
            assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
        assert float(ds["n_evals"][-1]) == 2.0
        assert "nx = 16" in ds.attrs["pipeline"]
    with xr.open_dataset(out / "particles.nc") as ds:
        assert ds.sizes["particle"] == 256
        assert ds.sizes["time"] == 3  # steps 0, 2, 4
        for name in ("x", "y", "u", "v", "rho", "p", "m", "e_gradgamma"):
            assert name in ds


def test_unwritable_output_dir_is_input_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    res = pipesph("run", str(PIPELINES / "euler.toml"), "--out", str(blocker / "sub"), "--quiet")
    assert res.returncode == 2
    assert "cannot be written" in res.stderr


def test_report_writes_the_figures(tmp_path):
    pytest.importorskip("matplotlib")
    from pipesph.api import run
    from pipesph.report import make_report

    run(PIPELINES / "euler.toml", {"nx": 16, "t_end": 0.0025, "output_every": 2},
        out_dir=tmp_path / "euler")
    written = make_report([tmp_path / "euler"], tmp_path / "figs")
    names = {p.name for p in written}
    assert {"energy.png", "residuals.png", "snapshot_euler.png"} <= names
    for path in written:
        assert path.stat().st_size > 10_000  # a real picture, not an empty canvas
    res = pipesph("report", str(tmp_path / "nothing"), "--out", str(tmp_path / "f2"))
    assert res.returncode == 2 and "no series.nc" in res.stderr
