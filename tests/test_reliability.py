"""Reliability: any killed run can be resumed, provenance stays honest, run folders never lose
data, times are exact, and summaries describe the invocation that printed them.

1. a run killed before its first checkpoint resumes from the start; checkpoints also come by
   wall-clock time; both resumes repeat the uninterrupted run bit for bit;
2. resume refuses overrides that would change what was computed so far (exit 2 naming the
   parameter) and records the accepted ones in the provenance history (pipeline.resolved.toml,
   the NetCDF attribute ``pipeline``) and in run.json;
3. run folders: the default name reflects the overrides; a folder holding another run is
   refused unless ``--overwrite`` (which clears stale files); a pipeline that fails validation
   creates nothing; one process per folder (a lock, stale locks taken over);
4. the last step lands exactly on ``t_end``; times are exact multiples of dt;
5. progress and summaries count this invocation only; ``run.json`` in every run folder;
   interrupts exit 4 quickly at any moment, start-up included.

The simulations are the jets with Heun at nx = 16 (dt = 6.25e-4 s). Subprocesses run only
where a process must be killed or interrupted; they start together and the resumes run
in-process.
"""
from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import time
import tomllib
import types
from contextlib import redirect_stderr
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr
from cli_processes import checkpoint_step, cli, finish, freeze, n_records, start, wait_until
from conftest import PIPELINES

from pipesph import Param, Tool, api, hookimpl
from pipesph.cli import main
from pipesph.testing import context, make_state, make_tool, run_tool, use_plugin

DT = 0.5 * (2.0 / 16) / 100.0  # Co dx / c0
N_STEPS = 24
HEUN = ["run", PIPELINES / "heun.toml", "--set", "nx=16", "--set", f"t_end={N_STEPS * DT}",
        "--set", "output_every=5"]
SMALL = ["run", PIPELINES / "heun.toml", "--set", "nx=16", "--set", "t_end=0.0049",
         "--set", "output_every=2"]  # 8 steps, the last one shortened


# --- helpers ---------------------------------------------------------------------------------

def handles_sigterm(pid: int) -> bool:
    """Whether the process has installed its SIGTERM handler (pipesph.cli.main started)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            caught = next(line for line in f if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(int(caught.split()[1], 16) >> (signal.SIGTERM - 1) & 1)


def arrays(path: Path) -> dict:
    with xr.open_dataset(path) as ds:
        return {name: ds[name].values.copy() for name in ds.variables}


def times(data: dict) -> np.ndarray:
    return data["time"] if "time" in data else data["t"]


def assert_same_arrays(a: dict, b: dict, label: str):
    assert sorted(a) == sorted(b), label
    for name in a:
        assert a[name].shape == b[name].shape and \
            np.array_equal(a[name], b[name], equal_nan=True), f"{label}: {name} differs"


def assert_same_run(out: Path, ref: Path):
    """Bit for bit: every record of both files, and the final state."""
    for name in ("series.nc", "particles.nc"):
        assert_same_arrays(arrays(out / name), arrays(ref / name), name)
    with h5py.File(out / "checkpoint.h5", "r") as fa, h5py.File(ref / "checkpoint.h5") as fb:
        assert sorted(fa["fields"]) == sorted(fb["fields"])
        for name in fa["fields"]:
            assert fa["fields"][name][()].tobytes() == fb["fields"][name][()].tobytes(), name
        sa, sb = dict(fa["scalars"].attrs), dict(fb["scalars"].attrs)
        assert sorted(sa) == sorted(sb)
        for name in sa:
            assert np.array_equal(sa[name], sb[name], equal_nan=True), name


def summary(out: Path) -> dict:
    return json.loads((out / "run.json").read_text())


def provenance(out: Path) -> dict:
    return tomllib.loads((out / "pipeline.resolved.toml").read_text())["provenance"]


# --- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (in-process)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    assert main([str(a) for a in HEUN] + ["--out", str(out), "-qq"]) == 0
    return out


@pytest.fixture(scope="module")
def killed(tmp_path_factory, reference):
    """Two runs SIGKILLed mid-way: 'early' before its first checkpoint (every 200 steps by
    default), 'clock' after a checkpoint written by wall-clock time (every 0.15 s, never by
    steps). While 'early' is frozen, a second run and a resume into its folder are tried."""
    base = tmp_path_factory.mktemp("killed")
    outs = {"early": base / "early", "clock": base / "clock"}
    # started one after the other: a run started beside a frozen one could end before its
    # turn to be killed
    procs = {"early": lambda: start(*HEUN, "--out", outs["early"], "-qq"),
             "clock": lambda: start(*HEUN, "--set", "checkpoint_every=1000", "--set",
                                    "checkpoint_seconds=0.15", "--out", outs["clock"], "-qq")}
    ready = {
        "early": lambda: n_records(outs["early"] / "series.nc") >= 3,
        "clock": lambda: (checkpoint_step(outs["clock"] / "checkpoint.h5") >= 1 and
                          n_records(outs["clock"] / "series.nc") >=
                          checkpoint_step(outs["clock"] / "checkpoint.h5") + 2),
    }
    left = {}
    for name, launch in procs.items():
        proc = launch()
        while True:
            wait_until(proc, ready[name], what=f"the moment to kill '{name}'")
            freeze(proc)
            if ready[name]():
                break
            proc.send_signal(signal.SIGCONT)
        if name == "early":  # the folder is in use: a second run and a resume are refused
            err = io.StringIO()
            with redirect_stderr(err):
                left["second_run"] = main([str(a) for a in HEUN] + ["--out", str(outs[name]),
                                                                     "-qq", "--overwrite"])
                left["second_resume"] = main(["resume", str(outs[name]), "-qq"])
            left["second_err"] = err.getvalue()
            left["pid"] = proc.pid
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        left[name] = {"checkpoint": checkpoint_step(outs[name] / "checkpoint.h5"),
                      "records": n_records(outs[name] / "series.nc"),
                      "lock": (outs[name] / api.LOCK_NAME).exists(),
                      "run.json": summary(outs[name])}
    return outs, left


# --- 1. resume any killed run ----------------------------------------------------------------

@pytest.mark.slow
def test_resume_without_a_checkpoint_restarts_and_matches_the_uninterrupted_run(killed,
                                                                                 reference,
                                                                                 capsys):
    outs, left = killed
    out, early = outs["early"], left["early"]
    assert early["checkpoint"] == -1 and 3 <= early["records"] < N_STEPS + 1
    assert early["run.json"]["status"] == "running"  # what SIGKILL leaves
    assert early["lock"], "the killed run's lock file is left behind (stale)"
    rc, _out, err = cli(capsys, "resume", out, "-q")
    assert rc == 0, err
    assert f"done: {N_STEPS} steps to t = " in err  # from the start
    assert_same_run(out, reference)
    assert not (out / api.LOCK_NAME).exists(), "the stale lock was taken over and released"
    record = summary(out)
    assert [i["status"] for i in record["invocations"]] == ["killed", "finished"]
    assert record["status"] == "finished" and record["steps"] == N_STEPS
    assert [h["action"] for h in provenance(out)["history"]] == ["run", "resume"]
    assert provenance(out)["history"][1]["from_checkpoint"] is False


@pytest.mark.slow
def test_checkpoints_by_wall_clock_time_resume_bit_for_bit(killed, reference, capsys):
    outs, left = killed
    out, clock = outs["clock"], left["clock"]
    assert 1 <= clock["checkpoint"] < N_STEPS, "checkpoint_every = 1000: only the clock wrote it"
    assert clock["records"] >= clock["checkpoint"] + 2
    rc, _out, err = cli(capsys, "resume", out, "-q")
    assert rc == 0, err
    steps = N_STEPS - clock["checkpoint"]
    assert f"done: {steps} steps (steps {clock['checkpoint']} to {N_STEPS})" in err
    assert_same_run(out, reference)
    assert provenance(out)["history"][1]["from_step"] == clock["checkpoint"]


@pytest.mark.slow
def test_two_processes_in_one_folder_the_second_exits_2(killed):
    _outs, left = killed
    assert left["second_run"] == 2 and left["second_resume"] == 2, left["second_err"]
    assert left["second_err"].count(f"another pipesph process (pid {left['pid']})") == 2
    assert "Traceback" not in left["second_err"]


def test_stale_lock_of_a_dead_process_is_taken_over_and_a_live_one_refused(tmp_path, capsys):
    out = tmp_path / "run"
    tiny = ["run", PIPELINES / "heun.toml", "--set", "nx=8", "--set", "t_end=0.0025", "-qq",
            "--out", out]
    out.mkdir()
    lock = api.FolderLock(out).acquire()  # held (by this process, through another open file)
    try:
        rc, _out, err = cli(capsys, *tiny)
        assert rc == 2 and f"another pipesph process (pid {os.getpid()})" in err, err
        assert not (out / api.RESOLVED_NAME).exists()
    finally:
        lock.release()
    dead = subprocess.Popen(["true"])
    dead.wait()
    (out / api.LOCK_NAME).write_text(f"{dead.pid} somehost 2020-01-01T00:00:00\n")
    rc, _out, err = cli(capsys, *tiny)
    assert rc == 0, err
    assert not (out / api.LOCK_NAME).exists(), "released at the end"


# --- 2. resume: overrides and provenance -----------------------------------------------------

@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A finished 8-step run (the last step shortened to land on t_end = 0.0049 s)."""
    out = tmp_path_factory.mktemp("small") / "run"
    assert main([str(a) for a in SMALL] + ["--out", str(out), "-qq"]) == 0
    return out


@pytest.fixture
def small(small_run, tmp_path):
    """A copy of the finished small run, for a test to resume or overwrite."""
    return Path(shutil.copytree(small_run, tmp_path / "small"))


@pytest.mark.parametrize("setting, names", [
    ("nx=40", ["'nx'", "tool 'setup.case' key 'nx'"]),
    ("courant=0.25", ["'courant'", "tool 'dt' key 'courant'"]),
    ("precision=float32", ["'precision'", "precision"]),
    ("analysis=false", ["'analysis'", "'enabled' flag"]),
    ("t_end=0.001", ["t_end must not be earlier", "t = 0.0049 s (step 8)"]),
])
def test_resume_refuses_overrides_that_change_what_was_computed(small, capsys, setting, names):
    before = {p.name: p.read_bytes() for p in small.iterdir()}
    rc, _out, err = cli(capsys, "resume", small, "--set", setting)
    assert rc == 2, err
    name = setting.split("=")[0]
    assert err.startswith("pipesph: error:") and f"key '--set {name}'" in err, err
    for fragment in names:
        assert fragment in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    after = {p.name: p.read_bytes() for p in small.iterdir()}
    assert after == before, "a refused resume changes nothing"


def test_resume_accepts_safe_overrides_and_keeps_the_history(small, capsys):
    first = provenance(small)
    rc, _out, err = cli(capsys, "resume", small, "--set", "t_end=0.0074", "--set",
                        "max_energy_change=2.0", "--set", "nx=16", "-q")
    assert "done: 4 steps (steps 8 to 12)" in err
    assert rc == 0, err
    prov = provenance(small)
    assert prov["overrides"] == first["overrides"] == {"nx": 16, "t_end": 0.0049,
                                                       "output_every": 2}
    runs, resumes = prov["history"]
    assert runs["action"] == "run" and runs["overrides"] == first["overrides"]
    assert runs["command"].startswith("pipesph run ")
    assert resumes["action"] == "resume" and resumes["from_step"] == 8
    assert resumes["overrides"] == {"t_end": 0.0074, "max_energy_change": 2.0, "nx": 16}
    assert resumes["command"].startswith("pipesph resume ")
    for entry in (runs, resumes):
        assert entry["time"] and entry["pipesph"] and entry["numba"] and entry["python"]
    resolved = (small / "pipeline.resolved.toml").read_text()
    assert tomllib.loads(resolved)["parameters"]["t_end"] == 0.0074
    for name in ("series.nc", "particles.nc"):  # the files carry the history too
        with xr.open_dataset(small / name) as ds:
            assert ds.attrs["pipeline"] == resolved, name
            assert ds.attrs["param_t_end"] == 0.0074, name  # the resume's, as the pipeline's
            assert ds.attrs["param_max_energy_change"] == 2.0, name
            lines = ds.attrs["history"].splitlines()  # one line per invocation
            assert len(lines) == 2 and "pipesph resume " in lines[1], (name, lines)
    s = arrays(small / "series.nc")
    assert s["step"].tolist() == list(range(13)) and times(s)[-1] == 0.0074
    assert np.array_equal(times(s)[9:12], 0.0049 + np.arange(1, 4) * DT)  # t0 + k dt
    record = summary(small)
    assert [i["action"] for i in record["invocations"]] == ["run", "resume"]
    assert record["invocations"][1]["from_step"] == 8
    assert record["invocations"][1]["steps"] == 4 and record["steps"] == 12


# --- 5. honest summaries ---------------------------------------------------------------------

def test_resume_reports_the_steps_and_rate_of_this_invocation(small, capsys):
    rc, out, err = cli(capsys, "resume", small, "--set", "t_end=0.0074")
    assert rc == 0, err
    found = re.search(r"done: (\d+) steps \(steps 8 to 12\) to t = 0\.0074 s with 256 particles "
                      r"in ([\d.]+) s \(([\d.e+]+) steps/s", out)
    assert found, out
    steps, wall, rate = int(found.group(1)), float(found.group(2)), float(found.group(3))
    # the printed wall time is rounded: the rate agrees with some wall time that prints so
    places = len(found.group(2).partition(".")[2])
    half = 0.5 * 10.0**-places
    assert steps == 4
    assert steps / (wall + half) * 0.9 <= rate <= steps / max(wall - half, 1e-9) * 1.1
    bar = err.replace("\r", "\n")
    assert "t=0.0049/0.0074" in bar or "t=0.0074/0.0074" in bar, err  # from where it was
    assert not re.search(r"-\d", bar), err
    rc, out, err = cli(capsys, "resume", small)  # nothing left to do
    assert rc == 0, err
    assert out.startswith("nothing to do: the run is at step 12, t = 0.0074 s"), out
    assert "%|" not in err and "steps/s" not in out, (out, err)
    assert summary(small)["invocations"][-1]["steps"] == 0


def test_run_json_is_written_for_finished_and_diverged_runs(small, tmp_path, capsys):
    record = summary(small)
    assert record["status"] == "finished" and record["exit_code"] == 0
    assert record["steps"] == 8 and record["particles"] == 256 and record["t"] == 0.0049
    assert record["n_evals"] == 2 * 8 + 1  # Heun, plus the initial evaluation
    assert record["n_evals_analysis"] == 8
    assert record["threads"] >= 1 and record["versions"]["pipesph"]
    assert record["versions"]["plugins"]["pipesph"]
    assert record["command"].startswith("pipesph run ") and "--set nx=16" in record["command"]
    assert record["started"] <= record["ended"] and record["wall_s"] > 0
    out = tmp_path / "blowup"
    rc, _out, err = cli(capsys, "run", PIPELINES / "euler.toml", "--set", "nx=16", "--set",
                        "courant=5", "--set", "t_end=0.1", "--out", out, "-qq")
    assert rc == 3, err
    record = summary(out)
    assert record["status"] == "diverged" and record["exit_code"] == 3
    assert "diverged" in record["message"] or "unstable" in record["message"]
    assert 1 <= record["steps"] <= 4


def test_quiet_levels_and_the_compile_notice(tmp_path, capsys, monkeypatch):
    """Where the notice goes at each quiet level (whether numba compiles is decided by its
    own compile events: tests/test_interrupts.py runs cold and warm caches for real)."""
    import contextlib

    from pipesph.engine import interrupts

    depth = [0]

    @contextlib.contextmanager
    def always(notice):  # as if numba compiled: said once per command (the blocks nest)
        depth[0] += 1
        if depth[0] == 1:
            notice("compiling kernels (first run only; cached afterwards)")
        try:
            yield
        finally:
            depth[0] -= 1

    monkeypatch.setattr(interrupts, "compile_notice", always)
    tiny = ["run", PIPELINES / "heun.toml", "--set", "nx=8", "--set", "t_end=0.00125"]
    rc, out, err = cli(capsys, *tiny, "--out", tmp_path / "a")
    assert rc == 0 and out.startswith("done: 1 steps") and \
        "pipesph: compiling kernels (first run only" in err
    rc, out, err = cli(capsys, *tiny, "--out", tmp_path / "b", "-q")
    lines = err.strip().splitlines()
    assert rc == 0 and out == "" and len(lines) == 2, err
    assert lines[0].startswith("pipesph: compiling kernels") and "pipesph: done: 1 steps" in lines[1]
    rc, out, err = cli(capsys, *tiny, "--out", tmp_path / "c", "-qq")
    assert rc == 0 and out == "" and err == ""


# --- 3. run folders --------------------------------------------------------------------------

def test_default_folder_names_reflect_the_overrides(tmp_path, capsys, monkeypatch):
    name = api.default_out_dir
    assert name("heun") == Path("runs/heun")
    assert name("heun", {"nx": 60}) == Path("runs/heun,nx=60")
    assert name("heun", {"t_end": 0.04, "nx": 60}) == name("heun", {"nx": 60, "t_end": 0.04})
    assert name("heun", {"nx": 60}) != name("heun", {"nx": 80})
    assert name("tgv_heun", {"analysis": False}, ["pipesph:modifiers/energy_exact.toml"]) == \
        Path("runs/tgv_heun+energy_exact,analysis=false")
    odd = name("heun", {"solver": "a/b c"})
    assert re.fullmatch(r"heun,solver=a_b_c-[0-9a-f]{8}", odd.name), odd
    assert odd != name("heun", {"solver": "a_b_c"}) and odd.parent == Path("runs")
    assert len(name("heun", {f"p{k}": 1.5 for k in range(30)}).name) < 80
    monkeypatch.chdir(tmp_path)
    rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", "--set", "nx=8", "--set",
                        "t_end=0.00125", "-qq")
    assert rc == 0, err
    assert (tmp_path / "runs" / "heun,nx=8,t_end=0.00125" / "series.nc").exists()


def test_a_run_never_overwrites_another_runs_outputs(small, capsys):
    (small / "last_good_state.h5").write_bytes((small / "checkpoint.h5").read_bytes())
    (small / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in small.iterdir()}
    rc, _out, err = cli(capsys, *SMALL, "--set", "output_every=4", "--out", small, "-qq")
    assert rc == 2, err
    assert "holds the outputs of another run" in err and "--overwrite" in err
    assert "pipesph resume" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in small.iterdir()} == before
    rc, _out, err = cli(capsys, *SMALL, "--set", "output_every=4", "--out", small, "-qq",
                        "--overwrite")
    assert rc == 0, err
    assert not (small / "last_good_state.h5").exists(), "stale files are cleared"
    assert (small / "notes.txt").read_text() == "mine", "files that are not a run's stay"
    assert len(summary(small)["invocations"]) == 1
    assert provenance(small)["overrides"]["output_every"] == 4


def test_a_run_that_fails_validation_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for bad in (["--set", "courant=-1"], ["--set", "nq=3"], ["--set", "nx=4.5"]):
        rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", *bad, "--out",
                            tmp_path / "deep" / "out", "-qq")
        assert rc == 2, err
        rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", *bad, "-qq")
        assert rc == 2, err
    assert list(tmp_path.iterdir()) == []


# --- 4. exact times --------------------------------------------------------------------------

def test_the_last_step_lands_exactly_on_t_end(small):
    s = arrays(small / "series.nc")
    t, dt = times(s), s["dt"]
    assert t[-1] == 0.0049 and s["step"].tolist() == list(range(9))
    assert np.all(dt[:-1] == DT) and dt[-1] == pytest.approx(0.0049 - 7 * DT) and dt[-1] < DT
    assert np.array_equal(t[:-1], np.arange(8) * DT)
    with xr.open_dataset(small / "particles.nc") as ds:
        assert ds["time"].values[-1] == 0.0049


def test_the_steps_parameter_stops_the_run_after_that_many_steps(tmp_path, capsys):
    rc, _out, err = cli(capsys, *SMALL, "--set", "steps=3", "--out", tmp_path / "run", "-qq")
    assert rc == 0, err
    s = arrays(tmp_path / "run" / "series.nc")
    assert s["step"].tolist() == [0, 1, 2, 3] and times(s)[-1] == 3 * DT  # before t_end


def test_snapshot_times_are_exact_multiples_of_dt(tmp_path, capsys):
    out = tmp_path / "run"
    rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", "--set", "nx=16", "--set",
                        "t_end=0.03", "--set", "output_every=16", "--set", "analysis=false",
                        "--out", out, "-qq")
    assert rc == 0, err
    assert sum([DT] * 32) != 0.02  # what accumulating dt gave
    with xr.open_dataset(out / "particles.nc") as ds:
        assert ds["time"].values.tolist() == [0.0, 0.01, 0.02, 0.03]
        assert float(ds.sel(time=0.02)["time"]) == 0.02
    s = arrays(out / "series.nc")
    assert np.array_equal(times(s), np.arange(49) * DT)


def test_time_loop_lands_on_t_end_and_computes_times_from_the_step_count():
    ctx = context()
    loop = make_tool("loop.time", ctx, body=[make_tool("time.advance", ctx)], t_end=0.95)
    st = make_state(scalars={"dt": 0.1})
    run_tool(loop, st, ctx)
    assert st.scalars["step"] == 10 and st.scalars["t"] == 0.95
    assert st.scalars["dt"] == pytest.approx(0.05)
    loop = make_tool("loop.time", ctx, body=[make_tool("time.advance", ctx)], t_end=1.0)
    st = make_state(scalars={"dt": 0.1})
    seen = []
    loop.body.append(_Watch("watch", {}, ctx, seen=seen))
    run_tool(loop, st, ctx)
    assert seen == [k * 0.1 for k in range(1, 11)] and st.scalars["dt"] == 0.1
    # continued (a resume with a later t_end): multiples of dt from where it stopped
    st.scalars["dt"] = 0.1
    seen.clear()
    loop = make_tool("loop.time", ctx, body=[make_tool("time.advance", ctx),
                                             _Watch("watch", {}, ctx, seen=seen)], t_end=1.25)
    run_tool(loop, st, ctx)
    assert seen[:2] == [11 * 0.1, 12 * 0.1] and seen[-1] == 1.25 and len(seen) == 3


class _Watch(Tool):
    """Records t after each step."""

    name = "test.watch"
    reads = ("t",)

    def __init__(self, id, params=None, context=None, *, seen=None):
        super().__init__(id, params, context)
        self.seen = seen

    def run(self, a):
        self.seen.append(a["t"])


# --- interrupts at any moment ----------------------------------------------------------------

class _SigintAtStep(Tool):
    """Test tool: the process sends itself SIGINT when the step counter reaches ``at``."""

    name = "test.sigint_at_step"
    observer = True
    reads_all = True
    at = Param(int, doc="the step after which SIGINT arrives")

    def run(self, a):
        if a.snapshot().scalars.get("step", 0) == self.at:
            os.kill(os.getpid(), signal.SIGINT)


@pytest.mark.slow
@pytest.mark.parametrize("at", [4, 5, 6, 10, 23])  # off and on the output_every = 5 schedule
def test_sigint_at_any_step_then_resume_repeats_the_uninterrupted_run(at, tmp_path, reference,
                                                                       capsys):
    """Deterministic: the signal arrives inside step ``at`` (after the snapshot writer ran),
    the run stops there with a checkpoint, and the resume leaves every file as the
    uninterrupted run's (an off-schedule last snapshot of the stopped run is dropped)."""
    hooks = types.ModuleType("sigint_plugin")
    hooks.pipesph_register_tools = hookimpl(lambda: [_SigintAtStep])
    modifier = tmp_path / "sigint.toml"
    modifier.write_text(f"""[[edit]]
op = "insert_after"
target = "snapshots"
  [[edit.tools]]
  id = "sigint"
  tool = "test.sigint_at_step"
  at = {at}
""")
    out = tmp_path / "run"
    with use_plugin(hooks, name="sigint_plugin"):
        rc, stdout, err = cli(capsys, *HEUN, "--with", modifier, "--out", out, "-q")
        assert rc == 4, err
        assert f"after step {at} " in stdout + err, stdout + err
        assert checkpoint_step(out / "checkpoint.h5") == at
        with xr.open_dataset(out / "particles.nc") as ds:
            assert ds.sizes["time"] == at // 5 + 1 + (at % 5 != 0)  # the last step recorded
        rc, _out, err = cli(capsys, "resume", out, "-qq")
        assert rc == 0, err
    assert_same_run(out, reference)



@pytest.mark.slow
def test_interrupts_exit_4_quickly_at_any_moment(tmp_path, reference, capsys):
    """SIGTERM as soon as the command has started (imports, loading), SIGINT once the run
    folder is prepared (kernels loading, initial evaluation), SIGTERM while it steps."""
    moments = {
        "start-up": (signal.SIGTERM, lambda out, proc: handles_sigterm(proc.pid)),
        "prepared": (signal.SIGINT, lambda out, proc: (out / "run.json").exists()),
        "stepping": (signal.SIGTERM, lambda out, proc: n_records(out / "series.nc") >= 2),
    }
    runs = {m: (tmp_path / m, start(*HEUN, "--out", tmp_path / m, "-qq")) for m in moments}
    sent, ended, results = {}, {}, {}
    deadline = time.monotonic() + 120
    while len(ended) < len(runs) and time.monotonic() < deadline:
        for moment, (out, proc) in runs.items():
            sig, ready = moments[moment]
            if moment not in sent:
                if ready(out, proc):
                    proc.send_signal(sig)
                    sent[moment] = time.monotonic()
                else:
                    assert proc.poll() is None, f"'{moment}' ended before its signal"
            elif moment not in ended and proc.poll() is not None:
                ended[moment] = time.monotonic()
        time.sleep(0.005)
    for moment, (_out, proc) in runs.items():
        rc, _stdout, err = finish(proc)
        results[moment] = (rc, err, ended.get(moment, time.monotonic()) - sent[moment])
    for moment, (rc, err, latency) in results.items():
        assert rc == 4, (moment, err)
        assert "Traceback" not in err and "internal error" not in err, (moment, err)
        assert latency < 5.0, f"{moment}: exit {latency:.1f} s after the signal"
    assert n_records(tmp_path / "stepping" / "series.nc") < N_STEPS + 1
    for moment in ("prepared", "stepping"):
        out = tmp_path / moment
        record = summary(out)
        assert record["status"] == "interrupted" and record["exit_code"] == 4, moment
        assert "continue with `pipesph resume" in results[moment][1], results[moment][1]
    rc, _out, err = cli(capsys, "resume", tmp_path / "prepared", "-qq")
    assert rc == 0, err
    assert_same_run(tmp_path / "prepared", reference)
