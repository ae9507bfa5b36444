"""One run on several MPI ranks (``mpiexec -n N pipesph run``) equals the serial run.

Each test starts ``mpiexec`` (MPICH from the ``mpich`` wheel, installed with the test extra)
on 1 to 4 ranks (oversubscribed on a 2-core machine) and compares the outputs, which are
written in the original particle order, with a serial run of the same pipeline: every
particle field within 1e-10 relative, energies within 1e-10 of E_k(0), and for the implicit
midpoint the same number of inner iterations in every step. Faults: SIGINT to mpiexec stops
every rank at one step with exit 4; a dead rank ends the job; a bad set-up is one line.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent
MPIEXEC = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
PIPESPH = str(BIN / "pipesph")
HERE = Path(__file__).parent

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (pip install pipesph[mpi])")]


def _env(**extra):
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    env.pop("PIPESPH_MPI", None)
    env.update(extra)
    return env


def run_serial(out, *args, env=None):
    cmd = [PIPESPH, "run", *args, "--out", str(out), "--overwrite", "-qq"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env or _env())


def run_ranks(n, out, *args, timeout=300):
    cmd = [MPIEXEC, "-n", str(n), PIPESPH, "run", *args, "--out", str(out), "--overwrite",
           "-qq"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env())


def _ok(proc):
    assert proc.returncode == 0, proc.stderr[-3000:]


def serial_and_ranks(tmp_path, ranks, *args):
    """Run ``args`` serially and on ``ranks`` ranks; the two output folders."""
    ser, par = tmp_path / "serial", tmp_path / "par"
    _ok(run_serial(ser, *args))
    _ok(run_ranks(ranks, par, *args))
    return ser, par


def fields_agree(a: Path, b: Path, rtol=1e-10):
    """Every particle variable of a/particles.nc within rtol (relative to its largest
    magnitude) of b's, and the same particles; returns the worst relative difference."""
    import xarray as xr

    with xr.open_dataset(a / "particles.nc") as x, xr.open_dataset(b / "particles.nc") as y:
        assert x.sizes == y.sizes
        worst = 0.0
        for name in x.data_vars:
            p, q = np.asarray(x[name], float), np.asarray(y[name], float)
            scale = max(np.nanmax(np.abs(p)), 1e-300)
            diff = np.nanmax(np.abs(p - q)) / scale if p.size else 0.0
            assert np.array_equal(np.isnan(p), np.isnan(q)), name
            assert diff <= rtol, f"{name}: {diff:.3g} relative"
            worst = max(worst, diff)
    return worst


def series(path: Path):
    import xarray as xr

    with xr.open_dataset(path / "series.nc") as ds:
        return ds.load()


def energies_agree(a: Path, b: Path, rtol=1e-10):
    x, y = series(a), series(b)
    assert np.array_equal(x["step"], y["step"])
    scale = float(x["E_k"][0])
    for name in ("E_k", "E_c", "E_total", "P_k", "P_c", "R_gradgamma"):
        if name in x:
            diff = np.nanmax(np.abs(np.asarray(x[name]) - np.asarray(y[name])))
            ref = scale if name.startswith("E") else np.nanmax(np.abs(np.asarray(x[name])))
            assert diff <= rtol * ref, f"{name}: {diff:.3g} against {ref:.3g}"
    return x, y


@pytest.fixture(scope="module")
def serial_jets(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial_jets")
    _ok(run_serial(out, "pipelines/heun.toml", "--set", "nx=20", "--set", "steps=40"))
    return out


def test_jets_heun_on_two_ranks_equals_the_serial_run_through_the_impact(serial_jets, tmp_path):
    _ok(run_ranks(2, tmp_path, "pipelines/heun.toml", "--set", "nx=20", "--set", "steps=40"))
    fields_agree(serial_jets, tmp_path)
    energies_agree(serial_jets, tmp_path)
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["ranks"] == 2 and summary["particles"] == 400
    assert summary["status"] == "finished"


@pytest.mark.parametrize("ranks", [2, 3])
def test_midpoint_anderson_iterates_as_often_as_serial_on_every_step(ranks, tmp_path):
    args = ("pipelines/implicit_midpoint.toml", "--set", "nx=20", "--set", "steps=25",
            "--set", "solver=anderson", "--set", "tolerance=1e-8", "--set", "iterations=40")
    ser, par = serial_and_ranks(tmp_path, ranks, *args)
    x, y = energies_agree(ser, par)
    evals = np.asarray(x["n_evals"])
    assert evals[1:].min() >= 3  # the loop did iterate (and stopped on the tolerance)
    assert np.array_equal(evals, np.asarray(y["n_evals"]))
    fields_agree(ser, par)


def test_dam_break_with_walls_gravity_and_shifting_on_two_ranks_equals_serial(tmp_path):
    ser, par = serial_and_ranks(tmp_path, 2, "pipelines/dam_break.toml", "--set", "nx=8",
                                "--set", "steps=15")
    fields_agree(ser, par)
    x, y = series(ser), series(par)
    for name in ("E_total", "E_g", "P_wall"):
        scale = float(np.nanmax(np.abs(np.asarray(x["E_k"]))) + abs(float(x["E_g"][0])))
        diff = np.nanmax(np.abs(np.asarray(x[name]) - np.asarray(y[name])))
        assert diff <= 1e-10 * scale, name


def test_a_piston_on_two_ranks_equals_serial(tmp_path):
    """Walls with prescribed motion (pipesph_walls:piston.toml): the moving wall rows and
    their reference positions migrate with their particles and are moved at every stage on
    whichever rank holds them."""
    ser, par = serial_and_ranks(tmp_path, 2, "pipesph_walls:hydrostatic_tank_heun.toml",
                                "--with", "pipesph_walls:piston.toml", "--set", "nx=20",
                                "--set", "steps=25")
    fields_agree(ser, par)
    x, y = series(ser), series(par)
    assert float(np.nanmax(np.asarray(x["P_wall_ext"]))) > 0  # the piston did push
    diff = np.nanmax(np.abs(np.asarray(x["E_total"]) - np.asarray(y["E_total"])))
    assert diff <= 1e-10 * float(np.asarray(x["E_total"])[0])


@pytest.mark.parametrize("ranks", [1, 2, 3, 4])
def test_decomposition_and_halo_hold_every_neighbour(ranks):
    """RCB by count (balanced to one particle; the distributed bisection finds the same
    regions), and every neighbour of every owned particle is owned or in the halo,
    periodic axis and a detached splash included (brute force)."""
    proc = subprocess.run([MPIEXEC, "-n", str(ranks), sys.executable,
                           str(HERE / "mpi" / "halo_exactness.py")],
                          capture_output=True, text=True, timeout=120, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [ln.split() for ln in proc.stdout.splitlines() if ln.startswith("OK")]
    assert sorted(int(ln[1]) for ln in lines) == list(range(ranks))
    assert sum(int(ln[2]) for ln in lines) == 600
    if ranks > 1:
        assert all(int(ln[3]) > 0 for ln in lines)


def test_checkpoint_of_two_ranks_resumes_serially_as_the_uninterrupted_run(serial_jets,
                                                                           tmp_path):
    _ok(run_ranks(2, tmp_path, "pipelines/heun.toml", "--set", "nx=20", "--set", "steps=20"))
    proc = subprocess.run([PIPESPH, "resume", str(tmp_path), "--set", "steps=40", "-qq"],
                          capture_output=True, text=True, timeout=300, env=_env())
    _ok(proc)
    fields_agree(serial_jets, tmp_path)
    energies_agree(serial_jets, tmp_path)


def long_run_on_two_ranks(out: Path) -> subprocess.Popen:
    """A long jets run on 2 ranks, returned once its first records are written."""
    cmd = [MPIEXEC, "-n", "2", PIPESPH, "run", "pipelines/heun.toml", "--set", "nx=20",
           "--set", "t_end=10", "--out", str(out), "-qq"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env())
    deadline = time.monotonic() + 120
    while not (out / "series.nc").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_to_mpiexec_stops_every_rank_at_one_step_with_exit_4(sig, tmp_path):
    proc = long_run_on_two_ranks(tmp_path)
    time.sleep(2.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 4, err[-2000:]
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps"] > 0
    s = series(tmp_path)  # readable, and the last record is the step the ranks stopped at
    assert int(s["step"][-1]) == summary["steps"]
    from pipesph.io.checkpoint import load_checkpoint

    state, _ = load_checkpoint(tmp_path / "checkpoint.h5")  # the whole set
    assert state.n == 400 and np.array_equal(np.sort(state.fields["id"]), np.arange(400))
    assert state.scalars["step"] == summary["steps"]


def test_a_dead_rank_ends_the_job_within_seconds(tmp_path):
    proc = long_run_on_two_ranks(tmp_path)
    ranks = subprocess.run(["pgrep", "-f", f"pipesph run .*{tmp_path}"], capture_output=True,
                           text=True).stdout.split()
    victims = [int(p) for p in ranks if int(p) != proc.pid]
    assert victims, "no rank process found"
    os.kill(victims[-1], signal.SIGKILL)
    start = time.monotonic()
    proc.communicate(timeout=30)
    assert proc.returncode != 0
    assert time.monotonic() - start < 10


def test_mpi4py_missing_under_a_launcher_is_one_line(tmp_path):
    fake = tmp_path / "fake"
    (fake / "mpi4py").mkdir(parents=True)
    (fake / "mpi4py" / "__init__.py").write_text("raise ImportError('no MPI library here')\n")
    env = _env(PMI_SIZE="2", PMI_RANK="0", PYTHONPATH=str(fake))
    proc = run_serial(tmp_path / "out", "pipelines/heun.toml", "--set", "nx=10",
                      "--set", "steps=2", env=env)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mpi4py" in lines[0] and "pipesph[mpi]" in lines[0]


def test_one_process_asking_for_the_distributed_mode_is_one_line(tmp_path):
    env = _env(PIPESPH_MPI="1")
    proc = run_serial(tmp_path / "out", "pipelines/heun.toml", "--set", "nx=10",
                      "--set", "steps=2", env=env)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mpiexec -n N" in lines[0]


def test_a_plain_run_imports_nothing_of_mpi(tmp_path):
    code = ("import sys, pipesph.api as api; "
            f"api.run('pipelines/heun.toml', {{'nx': 10, 'steps': 2}}, out_dir={str(tmp_path)!r}); "
            "print('mpi4py' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=_env())
    _ok(proc)
    assert proc.stdout.strip().splitlines()[-1] == "False"


def test_rebalancing_every_step_still_equals_serial(serial_jets, tmp_path):
    """``[pipeline] rebalance_above = 1`` makes parallel.migrate compute new RCB regions
    whenever the counts differ at all: particles change rank many times, results do not."""
    case = tmp_path / "rebalanced.toml"
    case.write_text('[pipeline]\nname = "rebalanced"\nextend = ["pipesph:heun.toml"]\n'
                    'rebalance_above = 1.0\n')
    out = tmp_path / "out"
    _ok(run_ranks(3, out, str(case), "--set", "nx=20", "--set", "steps=40"))
    fields_agree(serial_jets, out)
    s = series(out)
    assert int(s["rebalances"][-1]) >= 1 and int(s["migrated"].max()) > 0
    assert float(s["halo_rows"][-1]) > 0


def test_checkpoint_of_two_ranks_resumes_on_three(serial_jets, tmp_path):
    _ok(run_ranks(2, tmp_path, "pipelines/heun.toml", "--set", "nx=20", "--set", "steps=20"))
    proc = subprocess.run([MPIEXEC, "-n", "3", PIPESPH, "resume", str(tmp_path), "--set",
                           "steps=40", "-qq"], capture_output=True, text=True, timeout=300,
                          env=_env())
    _ok(proc)
    fields_agree(serial_jets, tmp_path)
    assert json.loads((tmp_path / "run.json").read_text())["ranks"] == 3


def test_check_shows_the_parallel_tools_without_mpi():
    proc = subprocess.run([PIPESPH, "check", "pipelines/dam_break.toml", "--ranks", "2",
                           "--show"], capture_output=True, text=True, timeout=120, env=_env())
    _ok(proc)
    out = proc.stdout
    for name in ("parallel.decompose", "parallel.migrate", "parallel.halo_select",
                 "parallel.halo "):
        assert name in out
    # the halo before the main group carries what its terms read, the walls' p included
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("sums_halo"))
    assert "p" in line.split(":")[-1].replace(" ", "").split(",")
    assert "2 ranks" in out.splitlines()[-1]


def test_a_tool_that_reduces_without_saying_how_is_refused():
    from pipesph.api import load
    from pipesph.engine.errors import PipelineError
    from pipesph.engine.tool import Tool
    from pipesph.engine.variables import Scalar
    from pipesph.parallel.distribute import RanksOnly, distribute

    class LocalSum(Tool):
        name = "test.local_sum"
        reads = ("m",)
        writes = (Scalar("mass_sum", units="kg"),)

        def run(self, a):
            a["mass_sum"] = float(a["m"].sum())

    pipeline = load("pipelines/heun.toml", {"nx": 10})
    loop = next(t for t in pipeline.walk() if getattr(t, "time_loop", False))
    loop.body.append(LocalSum("mass", {}, pipeline.context))
    pipeline.context.comm = RanksOnly(2)
    with pytest.raises(PipelineError, match="reduces_across_ranks"):
        distribute(pipeline)


@pytest.mark.parametrize("args", [
    ("pipelines/tgv_heun.toml", "--set", "nx=20", "--set", "steps=20"),
    ("pipelines/heun.toml", "--set", "nx=16", "--set", "steps=30",
     "--with", "pipesph_deltasph:deltasph.toml", "--with", "pipesph_shifting:shifting.toml"),
    ("pipelines/implicit_midpoint_exact.toml", "--set", "nx=16", "--set", "steps=10"),
    ("pipelines/euler.toml", "--set", "nx=16", "--set", "steps=12"),
    ("pipelines/rk4.toml", "--set", "nx=16", "--set", "steps=12"),
    ("pipelines/tgv_extruded.toml", "--set", "nx=16", "--set", "nz=8", "--set", "steps=4"),
    ("pipelines/tgv_heun.toml", "--set", "nx=20", "--set", "steps=12", "--set",
     "perturbation=0.05", "--set", "reinit_every=4", "--with",
     "pipesph:modifiers/density_reinit.toml"),
], ids=["periodic TGV", "deltasph+shifting", "energy-exact midpoint", "Euler", "RK4",
        "3-D extruded TGV", "density re-initialisation"])
def test_on_two_ranks_equals_serial(args, tmp_path):
    ser, par = serial_and_ranks(tmp_path, 2, *args)
    fields_agree(ser, par)
    energies_agree(ser, par)


@pytest.mark.tool("parallel.decompose", "parallel.migrate", "parallel.halo_select",
                  "parallel.halo")
@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_each_parallel_tool_alone(ranks):
    """tests/mpi/tools_alone.py: decompose partitions the ids with balanced counts, migrate
    sends every moved particle to the owner of its box, halo_select + the search + halo
    give every rank all its particles' neighbours (brute force)."""
    proc = subprocess.run([MPIEXEC, "-n", str(ranks), sys.executable,
                           str(HERE / "mpi" / "tools_alone.py")],
                          capture_output=True, text=True, timeout=120, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("OK partition")


def test_a_blow_up_stops_every_rank_as_the_serial_run_stops(tmp_path):
    """Euler at Co 2 is unstable: the energy check stops the run at the same step with exit
    3 on every rank, one message (rank 0's, naming the same particle as serially) and one
    last_good_state.h5 holding every particle."""
    args = ("pipelines/euler.toml", "--set", "nx=16", "--set", "courant=2", "--set",
            "steps=200")
    ser, par = tmp_path / "serial", tmp_path / "par"
    one = run_serial(ser, *args)
    two = run_ranks(2, par, *args)
    assert one.returncode == two.returncode == 3
    assert two.stderr.count("pipesph: error:") == 1
    message = json.loads((par / "run.json").read_text())["message"]
    assert message.split(" Last good")[0] == \
        json.loads((ser / "run.json").read_text())["message"].split(" Last good")[0]
    from pipesph.io.checkpoint import load_checkpoint

    state, _ = load_checkpoint(par / "last_good_state.h5")
    assert state.n == 256
