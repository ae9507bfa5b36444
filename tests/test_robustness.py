"""Robustness: pipesph never loses work and never answers bad input with a cryptic error.

* a corpus of malformed pipelines (``tests/bad_inputs/*.toml``, each with its expected message
  fragments in ``# expect:`` header lines) and bad ``--set`` values: exit status 2, a short
  message naming the file, the tool id and the key, and what was expected; no traceback;
* blow-ups stop within one step (exit 3) and keep the last good state and the series;
* SIGKILL then ``pipesph resume`` repeats the uninterrupted run bit for bit;
* SIGTERM / SIGINT stop cleanly after a step with a checkpoint (exit 4), then resume;
* particles far away (1e9 m, inf, NaN) never crash the neighbour search or the writers;
* a pipeline names only installed tools, and no string of it is ever executed as code.

Header lines of a bad-input file (comments before anything else)::

    # expect: fragment | another fragment     (all must appear in stderr)
    # args: --set nx=3                         (extra command-line arguments, optional)
    # names: other.toml                        (the file the message must name; default: this one)
    # bug: what the package does wrong          (marks the case xfail(strict) until fixed)

Most cases run in-process through ``pipesph.cli.main`` (imports cost seconds per process);
a handful run as real subprocesses to prove exit codes and the absence of tracebacks end to
end. The run-based tests start their subprocesses concurrently where they can.
"""
from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr
from cli_processes import checkpoint_step, cli, finish, freeze, n_records, start, wait_until
from conftest import PIPELINES, ROOT

BAD = Path(__file__).resolve().parent / "bad_inputs"
FIXTURES = sorted(BAD.glob("*.toml"))
PY = sys.executable


# --- helpers ---------------------------------------------------------------------------------

def header(path: Path) -> dict:
    """The ``# key: value`` lines at the top of a bad-input file."""
    meta = {"expect": [], "args": [], "bug": None, "names": path.name}
    for line in path.read_text(errors="replace").splitlines():
        if not line.startswith("#"):
            break
        key, sep, value = line[1:].strip().partition(":")
        key = key.strip()
        if not sep or key not in meta:
            continue
        if key == "expect":
            meta["expect"] += [f.strip() for f in value.split(" | ") if f.strip()]
        elif key == "args":
            meta["args"] += shlex.split(value)
        elif key == "names":
            meta["names"] = value.split()[0]
        else:
            meta["bug"] = value.strip()
    return meta


def assert_refused(rc, err: str, fragments=(), names=None):
    """Exit status 2 and a short, specific message without a traceback."""
    context = f"exit status {rc}, stderr:\n{err}"
    assert rc == 2, context
    assert "Traceback" not in err, context
    assert "internal error" not in err, context
    lines = err.strip().splitlines()
    assert 1 <= len(lines) <= 3, context
    assert lines[0].startswith("pipesph: error:"), context
    assert len(err) < 600, f"message too long ({len(err)} characters):\n{err}"
    if names:
        assert names in err, f"the message does not name {names!r}:\n{err}"
    for fragment in fragments:
        assert fragment in err, f"missing {fragment!r} in:\n{err}"


def series(path: Path) -> dict[str, np.ndarray]:
    with xr.open_dataset(path) as ds:
        data = {name: ds[name].values.copy() for name in ds.variables}
    return data


def times(data: dict) -> np.ndarray:
    """The time coordinate of a series (``time``; ``t`` in files of pipesph <= 0.1)."""
    return data["time"] if "time" in data else data["t"]


def checkpoint_arrays(path: Path) -> tuple[dict, dict]:
    with h5py.File(path, "r") as f:
        fields = {name: ds[()] for name, ds in f["fields"].items()}
        scalars = dict(f["scalars"].attrs.items())
    return fields, scalars


def assert_same_series(a: dict, b: dict, label: str) -> None:
    assert sorted(a) == sorted(b), label
    for name, value in a.items():
        other = b[name]
        assert value.shape == other.shape, f"{label}: {name} {value.shape} vs {other.shape}"
        assert np.array_equal(value, other, equal_nan=True), f"{label}: {name} differs"


def assert_same_checkpoint(path_a: Path, path_b: Path) -> None:
    fa, sa = checkpoint_arrays(path_a)
    fb, sb = checkpoint_arrays(path_b)
    assert sorted(fa) == sorted(fb)
    for name in fa:
        assert fa[name].dtype == fb[name].dtype, name
        assert fa[name].tobytes() == fb[name].tobytes(), f"field {name!r} is not bit-for-bit equal"
    assert sorted(sa) == sorted(sb)
    for name, value in sa.items():
        assert np.array_equal(value, sb[name], equal_nan=True), f"scalar {name!r} differs"


# --- 1. the bad-input corpus -----------------------------------------------------------------

def _fixture_params():
    params = []
    for path in FIXTURES:
        bug = header(path)["bug"]
        marks = [pytest.mark.xfail(reason=bug, strict=True)] if bug else []
        params.append(pytest.param(path, marks=marks, id=path.stem))
    return params


def test_corpus_is_large_and_documented():
    assert len(FIXTURES) >= 30
    for path in FIXTURES:
        assert header(path)["expect"], f"{path.name}: no '# expect:' line"
        assert path.stat().st_size < 1500, f"{path.name}: keep bad inputs small"


@pytest.mark.parametrize("path", _fixture_params())
def test_bad_pipeline_is_refused(path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    meta = header(path)
    rc, out, err = cli(capsys, "check", path.relative_to(ROOT), *meta["args"])
    assert "OK" not in out
    # the message names the file holding the mistake: this one unless '# names:' says which
    assert_refused(rc, err, meta["expect"], names=meta["names"])


NONFINITE = ("non-finite numbers are accepted as parameter values (TOML nan/inf, --set "
             "t_end=nan); params._coerce / loader.apply_overrides should refuse them")

SET_CASES = [
    # (pipeline, --set values, expected fragments, bug or None)
    ("euler.toml", ["nx=0"],
     ["tool 'setup.case'", "key 'nx'", "expected a value >= 4", "$nx"], None),
    ("euler.toml", ["nx=-3"], ["key 'nx'", "expected a value >= 4", "got -3"], None),
    ("tgv_euler.toml", ["nx=4"], ["key 'nx'", "expected a value >= 8", "got 4"], None),
    ("euler.toml", ["nx=16.5"], ["key '--set nx'", "expected an integer", "16.5"], None),
    ("euler.toml", ["nx=sixteen"], ["key '--set nx'", "expected an integer", "'sixteen'"], None),
    ("euler.toml", ["nx=[16, 16]"], ["key '--set nx'", "expected an integer"], None),
    ("euler.toml", ["courant=abc"], ["key '--set courant'", "expected a number", "'abc'"], None),
    ("heun.toml", ["courant=0"],
     ["tool 'dt'", "key 'courant'", "expected a value > 0", "$courant"], None),
    ("euler.toml", ["courant=-1"], ["tool 'dt'", "key 'courant'", "expected a value > 0"], None),
    ("implicit_midpoint.toml", ["iterations=0"],
     ["key 'count'", "expected a value >= 1", "$iterations"], None),
    ("implicit_midpoint.toml", ["tolerance=-1e-6"],
     ["key 'tolerance'", "expected a value >= 0"], None),
    ("implicit_midpoint.toml", ['tolerance="tight"'],
     ["key '--set tolerance'", "expected a number"], None),
    ("implicit_midpoint.toml", ["solver=newton"],
     ["key 'solver'", "expected one of", "'newton'"], None),
    ("euler.toml", ["h_over_dx=100"],
     ["tool 'kernel'", "key 'h_over_dx'", "expected a value in [0.5, 8.0]"], None),
    ("euler.toml", ["h_over_dx=0.2"],
     ["tool 'kernel'", "key 'h_over_dx'", "expected a value in [0.5, 8.0]"], None),
    ("euler.toml", ["Courant=0.5"],
     ["key '--set Courant'", "unknown parameter", "did you mean 'courant'"], None),
    ("euler.toml", ["nx"], ["--set expects NAME=VALUE", "'nx'"], None),
    ("euler.toml", ["analysis=1"], ["key '--set analysis'", "expected true or false"], None),
    ("euler.toml", ["precision=float16"], ["key 'pipeline.precision'", "'float16'"], None),
    ("euler.toml", ["precision=64"], ["key '--set precision'", "expected a string"], None),
    ("euler.toml", ["kernel=gauss"], ["tool 'kernel'", "unknown kernel 'gauss'"], None),
    ("euler.toml", ["t_end=0"], ["tool 'time'", "t_end > 0 or steps > 0"], None),
    ("tgv_euler.toml", ["Re=0"], ["key 'parameters.nu'", "division by zero"], None),
    ("euler.toml", ["output_every=0"], ["key 'every'", "expected a value >= 1"], None),
    ("euler.toml", ["t_end=nan"], ["t_end", "finite"], None),
    ("euler.toml", ["c0=inf"], ["c0", "finite"], None),
    ("heun.toml", ["courant=inf"], ["courant", "finite"], None),
]


@pytest.mark.parametrize(
    "pipeline, sets, fragments",
    [pytest.param(p, s, f, marks=[pytest.mark.xfail(reason=bug, strict=True)] if bug else [],
                  id=f"{Path(p).stem}:{' '.join(s)}") for p, s, f, bug in SET_CASES])
def test_bad_set_value_is_refused(pipeline, sets, fragments, capsys):
    args = ["check", PIPELINES / pipeline] + [a for s in sets for a in ("--set", s)]
    rc, _out, err = cli(capsys, *args)
    assert_refused(rc, err, fragments)


def test_unwritable_output_directory_is_refused(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    rc, _out, err = cli(capsys, "run", PIPELINES / "euler.toml", "--set", "nx=8", "--quiet",
                        "--out", blocker / "run")
    assert_refused(rc, err, ["key '--out'", "output directory", "cannot be written",
                             str(blocker / "run")])
    rc, _out, err = cli(capsys, "run", PIPELINES / "euler.toml", "--quiet", "--out", blocker)
    assert_refused(rc, err, ["key '--out'", "cannot be written"])


def test_resume_without_or_with_a_broken_checkpoint_is_refused(capsys, tmp_path):
    rc, _out, err = cli(capsys, "resume", tmp_path, "--quiet")
    assert_refused(rc, err, ["no checkpoint", "checkpoint.h5"])
    (tmp_path / "checkpoint.h5").write_bytes(b"\x89HDF\r\n\x1a\n garbage, not a checkpoint")
    rc, _out, err = cli(capsys, "resume", tmp_path, "--quiet")
    assert_refused(rc, err, ["unreadable checkpoint", "checkpoint.h5"])
    with h5py.File(tmp_path / "checkpoint.h5", "w") as f:  # valid HDF5, wrong content
        f.attrs["format_version"] = 1
    rc, _out, err = cli(capsys, "resume", tmp_path, "--quiet")
    assert_refused(rc, err, ["unreadable checkpoint", "checkpoint.h5"])


EXPRESSION_ERRORS = ("math errors inside an expression escape evaluate() as ValueError/"
                     "OverflowError/TypeError: exit 1 'internal error' instead of exit 2 naming "
                     "the key (pipesph/engine/expressions.py: evaluate/_eval)")


@pytest.mark.parametrize("expr, fragment", [
    pytest.param("= sqrt(-1)", "sqrt(-1)", id="sqrt-negative"),
    pytest.param("= log(0)", "log(0)", id="log-zero"),
    pytest.param("= exp(1000)", "exp(1000)", id="exp-overflow"),
    pytest.param("= 2.0 ** 5000", "2.0 ** 5000", id="pow-overflow"),
    pytest.param("= max()", "max()", id="call-no-arguments"),
    pytest.param("= sqrt(1, 2)", "sqrt(1, 2)", id="call-two-arguments"),
    pytest.param("= 10 ** 400", "nu", id="int-too-large-for-a-float"),
])
def test_expression_math_errors_are_input_errors(expr, fragment, capsys, write):
    path = write("expr.toml", f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n'
                              f'[parameters]\nnu = "{expr}"\n')
    rc, _out, err = cli(capsys, "check", path)
    assert_refused(rc, err, ["parameters.nu", fragment], names="expr.toml")


def test_expression_cannot_exhaust_the_machine():
    code = textwrap.dedent("""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        from pipesph.engine.expressions import ExpressionError, evaluate
        def lookup(name):
            raise KeyError(name)
        try:
            evaluate("= 10 ** 10 ** 10", lookup)
        except ExpressionError as exc:
            print("refused:", exc)
            sys.exit(0)
        except MemoryError:
            sys.exit(5)
        sys.exit(6)
    """)
    proc = subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        _out, err = proc.communicate(timeout=8)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("evaluating '= 10 ** 10 ** 10' did not stop within 8 s")
    assert proc.returncode == 0, (proc.returncode, err)


# --- plugins ---------------------------------------------------------------------------------

def _fake_plugin(where: Path, dist: str, module: str, source: str) -> None:
    """A module plus a ``*.dist-info`` registering it in the ``pipesph`` entry-point group."""
    (where / f"{module}.py").write_text(textwrap.dedent(source))
    info = where / f"{dist}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[pipesph]\n{module} = {module}\n")


PLUGINS = {
    "raises": ("""
        from pipesph import hookimpl

        @hookimpl
        def pipesph_register_tools():
            raise RuntimeError("registration exploded on purpose")
        """, ["plugin 'fake_raises'", "pipesph_register_tools", "exploded on purpose"]),
    # a plugin that fails to import is skipped with a warning, not an input error: see
    # tests/test_plugin_contracts.py::test_a_plugin_that_fails_to_import_is_skipped_with_one_warning
    "not_a_tool": ("""
        from pipesph import hookimpl

        @hookimpl
        def pipesph_register_tools():
            return [print]
        """, ["plugin 'fake_not_a_tool'", "not a Tool subclass"]),
    "name_clash": ("""
        from pipesph import Tool, hookimpl

        class Impostor(Tool):
            name = "eos.linear"

        @hookimpl
        def pipesph_register_tools():
            return [Impostor]
        """, ["'eos.linear' registered twice", "fake_name_clash"]),
    "kernel_without_name": ("""
        from pipesph import hookimpl

        @hookimpl
        def pipesph_register_kernels():
            return [object()]
        """, ["plugin 'fake_kernel_without_name'", "kernel without a name"]),
}


def test_plugin_raising_during_registration_exits_2_in_a_subprocess(tmp_path):
    source, fragments = PLUGINS["raises"]
    _fake_plugin(tmp_path, "fake-raises", "fake_raises", source)
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    rc, _out, err = finish(start("check", PIPELINES / "euler.toml", env=env), timeout=180)
    assert_refused(rc, err, fragments)


@pytest.mark.parametrize("kind", [k for k in PLUGINS if k != "raises"])
def test_bad_plugin_is_an_input_error(kind, tmp_path, monkeypatch, capsys):
    from pipesph.engine import registry

    source, fragments = PLUGINS[kind]
    module = f"fake_{kind}"
    _fake_plugin(tmp_path, module.replace("_", "-"), module, source)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, "_CACHE", {})  # rebuild the registry, restore it afterwards
    monkeypatch.delitem(sys.modules, module, raising=False)
    try:
        rc, _out, err = cli(capsys, "check", PIPELINES / "euler.toml")
    finally:
        sys.modules.pop(module, None)
    assert_refused(rc, err, fragments)


# --- end to end through real processes -------------------------------------------------------

def test_refusals_end_to_end_without_traceback(tmp_path):
    """Exit status and stderr of real processes (started together: imports cost seconds)."""
    cases = [
        (["check", BAD / "toml_syntax.toml"], ["invalid TOML", "toml_syntax.toml"]),
        (["check", BAD / "unknown_tool.toml"], ["unknown tool 'term.pressure_gradiant'"]),
        (["check", BAD / "expression_forbidden.toml"], ["not allowed in an expression"]),
        (["check", PIPELINES / "euler.toml", "--set", "courant=fast"], ["key '--set courant'"]),
        (["run", PIPELINES / "euler.toml", "--set", "nq=8", "--out", tmp_path / "r"],
         ["key '--set nq'", "did you mean 'nx'"]),
        (["check", tmp_path / "missing.toml"], ["missing.toml: file does not exist"]),
    ]
    procs = [start(*args, cwd=tmp_path) for args, _ in cases]
    debug = start("--debug", "check", BAD / "unknown_tool.toml", cwd=tmp_path)
    for proc, (_args, fragments) in zip(procs, cases):
        rc, _out, err = finish(proc, timeout=180)
        assert_refused(rc, err, fragments)
    rc, _out, err = finish(debug, timeout=180)
    assert rc == 2
    assert "Traceback" in err and "unknown tool 'term.pressure_gradiant'" in err
    assert not (tmp_path / "PWNED_BY_PIPELINE").exists()
    assert not (tmp_path / "r").exists()


# --- 6. safety -------------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["parameter", "tool-value", "enabled", "set-string", "kernel"])
def test_strings_that_look_like_code_are_never_executed(where, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "PWNED"
    code = f"__import__('os').system('touch {marker}')"
    base = f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n'
    extra = []
    if where == "parameter":
        text = base + f'[parameters]\nc0 = "= {code}"\n'
    elif where == "tool-value":
        text = base + f'[[edit]]\nop = "set"\ntarget = "dt"\nparams = {{ c0 = "= {code}" }}\n'
    elif where == "enabled":
        text = base + ('[[edit]]\nop = "insert_after"\ntarget = "dt"\n[[edit.tools]]\n'
                       f'id = "eos2"\ntool = "eos.linear"\nc0 = 1.0\nenabled = "= {code}"\n')
    elif where == "set-string":
        text, extra = base, ["--set", f"kernel== {code}"]
    else:
        text = base + f'[parameters]\nkernel = "{code}"\n'
    path = tmp_path / "evil.toml"
    path.write_text(text)
    rc, _out, err = cli(capsys, "run", path, "--quiet", "--set", "nx=8", *extra, "--out",
                        tmp_path / "out")
    why = "unknown kernel" if where == "kernel" else "not allowed in an expression"
    assert_refused(rc, err, [why, "__import__"])
    assert not marker.exists()
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").glob("*.nc"))


def test_only_installed_tools_can_be_named(capsys, write):
    for name in ("os.system", "builtins.eval", "pipesph.engine.loader.read_toml",
                 "pipesph.tools.eos:LinearEOS", "__import__"):
        path = write("t.toml", f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n'
                               f'[[edit]]\nop = "replace"\ntarget = "eos"\n'
                               f'  [[edit.tools]]\n  id = "eos"\n  tool = "{name}"\n')
        rc, _out, err = cli(capsys, "check", path)
        assert_refused(rc, err, [f"unknown tool {name!r}", "key 'tool'"], names="t.toml")


# --- 2. blow-ups -----------------------------------------------------------------------------

BLOWUP_DT = 5 * (2.0 / 16) / 100.0  # Co = 5, dx = 2 H / nx, c0 = 100


def _blow_up(out: Path, *extra) -> dict:
    """Explicit Euler on the jets at Co = 5: blows up within a few steps."""
    rc, _out, err = finish(start("run", PIPELINES / "euler.toml", "--set", "nx=16", "--set",
                                 "courant=5", "--set", "t_end=0.1", "--set", "output_every=1",
                                 *extra, "--out", out, "--quiet"), timeout=300)
    found = re.search(r"at step (\d+), t = (\S+) s", err)
    return {"rc": rc, "err": err, "out": out, "step": int(found.group(1)) if found else None,
            "t": float(found.group(2)) if found else None}


def _check_blow_up_stops_in_time(run: dict) -> None:
    err = run["err"]
    assert run["rc"] == 3, err
    assert "Traceback" not in err and "internal error" not in err
    lines = err.strip().splitlines()
    assert len(lines) <= 3 and lines[-1].startswith("pipesph: error:"), err
    assert run["step"] is not None, f"the message names no step and time:\n{err}"
    step = run["step"]
    assert 1 <= step <= 4 and run["t"] == pytest.approx(step * BLOWUP_DT, rel=1e-5), err
    # every completed step is in the (readable) outputs; the failing one is not
    s = series(run["out"] / "series.nc")
    assert s["step"].tolist() == list(range(step))
    assert np.allclose(times(s), BLOWUP_DT * np.arange(step))
    with xr.open_dataset(run["out"] / "particles.nc") as ds:
        assert ds.sizes["time"] == step and np.isfinite(ds["y"].values).all()


def _check_blow_up_names_particle_and_keeps_last_good_state(run: dict) -> None:
    err, step = run["err"], run["step"]
    assert re.search(r"particle \d+", err), f"the message names no particle:\n{err}"
    assert "last_good_state.h5" in err, err
    with h5py.File(run["out"] / "last_good_state.h5", "r") as f:  # the start of the failing step
        assert int(f["scalars"].attrs["step"]) == step - 1
        assert float(f["scalars"].attrs["t"]) == pytest.approx((step - 1) * BLOWUP_DT)
        rho = f["fields/rho"][()]
        assert np.isfinite(f["fields/r"][()]).all() and np.isfinite(f["fields/u"][()]).all()
        assert ((rho > 0.5) & (rho < 2.0)).all()


@pytest.fixture(scope="module")
def blow_up(tmp_path_factory):
    """The shipped pipeline, whichever of its checks stops the run first."""
    return _blow_up(tmp_path_factory.mktemp("blowup") / "run")


@pytest.mark.slow
def test_blow_up_exits_3_within_one_step_keeping_every_completed_record(blow_up):
    _check_blow_up_stops_in_time(blow_up)


@pytest.mark.slow
def test_blow_up_names_the_particle_and_saves_the_last_good_state(blow_up):
    _check_blow_up_stops_in_time(blow_up)
    _check_blow_up_names_particle_and_keeps_last_good_state(blow_up)


@pytest.mark.slow
def test_density_blow_up_is_stopped_by_the_state_check(tmp_path):
    """With any energy criterion relaxed, the density range stops the run (at step 4)."""
    from pipesph.engine.loader import load_document

    params = load_document(PIPELINES / "euler.toml")["parameters"]
    extra = ["--set", "max_energy_change=1e300"] if "max_energy_change" in params else []
    run = _blow_up(tmp_path / "run", *extra)
    _check_blow_up_stops_in_time(run)
    assert "density" in run["err"], run["err"]
    _check_blow_up_names_particle_and_keeps_last_good_state(run)


# --- 3./4. checkpoints, kills, interrupts, resume --------------------------------------------

N_STEPS = 40  # dt = 0.5 * (2 / 16) / 100 = 6.25e-4 s
MIDPOINT = ["run", PIPELINES / "implicit_midpoint.toml", "--set", "nx=16", "--set",
            f"t_end={N_STEPS * 6.25e-4}", "--set", "checkpoint_every=2", "--set", "output_every=3"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run, started at first use and awaited by ``reference()``."""
    out = tmp_path_factory.mktemp("reference") / "run"
    proc = start(*MIDPOINT, "--out", out, "--quiet")
    done = []

    def wait() -> Path:
        if not done:
            rc, _, err = finish(proc, timeout=600)
            assert rc == 0, err
            assert series(out / "series.nc")["step"].tolist() == list(range(N_STEPS + 1))
            done.append(out)
        return done[0]

    yield wait
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def assert_outputs_readable(out: Path) -> dict:
    """What a killed or interrupted run leaves: readable files, every step once, in order."""
    s = series(out / "series.nc")
    assert s["step"].tolist() == list(range(len(s["step"])))
    with xr.open_dataset(out / "particles.nc") as ds:
        assert ds.sizes["time"] >= 1 and np.isfinite(ds["x"].values).all()
    return s


def assert_same_state_as_reference(out: Path, ref: Path) -> None:
    assert_same_checkpoint(ref / "checkpoint.h5", out / "checkpoint.h5")


def assert_same_series_as_reference(out: Path, ref: Path, stopped_at: int) -> None:
    s_out, s_ref = series(out / "series.nc"), series(ref / "series.nc")
    steps = [int(k) for k in s_out["step"]]
    assert steps == list(range(N_STEPS + 1)), \
        f"each step exactly once (resumed from step {stopped_at}): {steps}"
    assert_same_series(s_out, s_ref, "series.nc")


def assert_snapshots_match_reference(out: Path, ref: Path) -> None:
    """Every snapshot of the uninterrupted run, equal, each once, and no other."""
    want = series(ref / "particles.nc")
    with xr.open_dataset(out / "particles.nc") as ds:
        times = ds["time"].values.tolist()
        assert len(set(times)) == len(times), f"a snapshot is recorded twice: {times}"
        got = {name: var.values.copy() for name, var in ds.variables.items()}
    assert_same_series(got, want, "particles.nc")


@pytest.fixture(scope="module")
def killed_run(reference, tmp_path_factory):
    """A run SIGKILLed a step or more after a checkpoint, what it left, then resumed."""
    out = tmp_path_factory.mktemp("killed") / "run"
    proc = start(*MIDPOINT, "--out", out, "--quiet")

    def ready():  # a checkpoint, and (at least) one more step recorded after it
        c = checkpoint_step(out / "checkpoint.h5")
        return c >= 2 and n_records(out / "series.nc") >= c + 2

    while True:  # freeze, make sure of what is on disk, then kill
        wait_until(proc, ready, what="a checkpoint plus a step")
        freeze(proc)
        if ready():
            break
        proc.send_signal(signal.SIGCONT)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    left = {"rc": proc.returncode, "checkpoint": checkpoint_step(out / "checkpoint.h5"),
            "records": n_records(out / "series.nc")}
    try:
        left["series"] = series(out / "series.nc")
        left["particles"] = series(out / "particles.nc")
    except Exception as exc:  # noqa: BLE001 - reported by the test below
        left["unreadable"] = f"{type(exc).__name__}: {exc}"
    rc, _, err = finish(start("resume", out, "--quiet"), timeout=600)
    left["resume"] = (rc, err)
    return out, left


@pytest.mark.slow
def test_sigkill_leaves_readable_outputs_with_every_completed_record(killed_run):
    _out, left = killed_run
    assert left["rc"] == -signal.SIGKILL
    assert "unreadable" not in left, left.get("unreadable")
    steps = [int(k) for k in left["series"]["step"]]
    assert steps == list(range(left["records"])), steps
    assert left["checkpoint"] + 1 < len(steps) <= N_STEPS
    assert np.isfinite(left["series"]["E_total"]).all()
    assert left["particles"]["time"].size >= 1


@pytest.mark.slow
def test_resume_after_sigkill_repeats_the_state_bit_for_bit(killed_run, reference):
    out, left = killed_run
    rc, err = left["resume"]
    assert rc == 0, err
    assert_same_state_as_reference(out, reference())


@pytest.mark.slow
def test_resume_after_sigkill_records_each_step_once_as_uninterrupted(killed_run, reference):
    out, left = killed_run
    assert left["resume"][0] == 0, left["resume"][1]
    assert_same_series_as_reference(out, reference(), left["checkpoint"])
    assert_snapshots_match_reference(out, reference())


@pytest.fixture(scope="module")
def interrupted_runs(reference, tmp_path_factory):
    """SIGTERM and SIGINT, each sent to its own run (started together) after 3 records."""
    runs = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        out = tmp_path_factory.mktemp(sig.name) / "run"
        runs[sig] = (out, start(*MIDPOINT, "--out", out))
    results = {}
    for sig, (out, proc) in runs.items():
        path = out / "series.nc"
        wait_until(proc, lambda path=path: n_records(path) >= 3, what="three records")
        proc.send_signal(sig)
    for sig, (out, proc) in runs.items():
        rc, stdout, err = finish(proc, timeout=300)
        stopped = {"rc": rc, "stdout": stdout, "err": err,
                   "checkpoint": checkpoint_step(out / "checkpoint.h5"),
                   "records": n_records(out / "series.nc")}
        stopped["series"] = series(out / "series.nc")
        stopped["particles"] = series(out / "particles.nc")
        results[sig] = (out, stopped)
    resumes = {sig: start("resume", out, "--quiet") for sig, (out, _) in results.items()}
    for sig, proc in resumes.items():
        results[sig][1]["resume"] = finish(proc, timeout=600)[::2]
    return results


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_interrupt_finishes_the_step_checkpoints_and_exits_4(sig, interrupted_runs):
    _out, st = interrupted_runs[sig]
    assert st["rc"] == 4, st["err"]
    assert "Traceback" not in st["err"] and "internal error" not in st["err"]
    assert f"stopped by {sig.name}" in st["stdout"], st["stdout"]
    steps = [int(k) for k in st["series"]["step"]]
    assert steps == list(range(len(steps)))  # readable, every step once
    assert 2 <= steps[-1] < N_STEPS
    assert st["checkpoint"] == steps[-1], "the checkpoint is the last completed step"
    assert st["records"] == len(steps), "the file header agrees with what was read"
    assert st["particles"]["time"][-1] == times(st["series"])[-1], "the last step is recorded"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_resume_after_interrupt_completes_the_run_as_uninterrupted(sig, interrupted_runs,
                                                                  reference):
    out, st = interrupted_runs[sig]
    rc, err = st["resume"]
    assert rc == 0, err
    ref = reference()
    assert_same_state_as_reference(out, ref)
    assert_same_series_as_reference(out, ref, st["checkpoint"])
    # the stopped run's last snapshot is dropped on resume when it was off schedule, and is
    # one of the reference's when on schedule: either way the files equal the reference's
    assert_snapshots_match_reference(out, ref)


# --- 5. open space ---------------------------------------------------------------------------

SUMS = ["term.shepard_gradient", "term.velocity_divergence", "term.pressure_gradient"]


def _lattice(n=6, dx=0.1):
    xs = (np.arange(n) + 0.5) * dx
    return np.array([(x, y) for y in xs for x in xs]), dx


@pytest.mark.parametrize("far", [[1e9, 1e9], [-1e9, 3.0], [1e300, -1e300], [np.inf, 0.0],
                                 [np.nan, np.nan], [-np.inf, np.nan]],
                         ids=["1e9", "-1e9", "1e300", "inf", "nan", "-inf-nan"])
def test_far_particles_never_crash_the_neighbour_search(far):
    from pipesph.testing import in_original_order, interactions, rates_state

    r0, dx = _lattice()
    n = len(r0)
    rng = np.random.default_rng(1)
    u0 = rng.normal(size=(n, 2))
    p0 = rng.normal(size=n)

    def sums(r, u, p):
        k = len(r)
        state = rates_state(r, u, np.ones(k), np.full(k, dx * dx), h=2 * dx, p=p)
        interactions(state, SUMS)
        return {f: in_original_order(state, f) for f in ("grad_gamma", "div_u", "grad_p")}

    ref = sums(r0, u0, p0)
    far_pts = np.array([far, far, [far[0], 0.0]], dtype=float)
    got = sums(np.vstack([r0, far_pts]), np.vstack([u0, np.ones((3, 2))]),
               np.concatenate([p0, np.ones(3)]))
    for name, value in ref.items():
        assert np.array_equal(got[name][:n], value), name  # the lattice does not notice


def test_far_particles_never_crash_the_writers(tmp_path):
    from pipesph.io.netcdf import ParticleWriter, SeriesWriter

    values = np.array([0.0, 1e9, -1e9, 1e300, np.inf, -np.inf, np.nan])
    spec = {"x": {"units": "m", "long_name": "x"}}
    with ParticleWriter(tmp_path / "p.nc", len(values), spec, {"title": "t"}) as w:
        w.append(0.0, {"x": values})
        w.append(1.0, {"x": values[::-1].copy()})
    with SeriesWriter(tmp_path / "s.nc", {"E": {"units": "J", "long_name": "E"}}) as w:
        for v in values:
            w.append(float(len(w)), {"E": float(v)})
    with xr.open_dataset(tmp_path / "p.nc") as ds:
        assert np.array_equal(ds["x"].values[0], values, equal_nan=True)
    with xr.open_dataset(tmp_path / "s.nc") as ds:
        assert np.array_equal(ds["E"].values, values, equal_nan=True)


@pytest.mark.slow
@pytest.mark.parametrize("speed", ["1e12", "1e200"])
def test_jets_flying_far_away_run_and_write(speed, tmp_path, capsys, write):
    """Without the blow-up checks, jets at an absurd speed fly to 1e9 m (or overflow): the run
    and its writers carry on; nothing crashes."""
    from pipesph.engine.loader import iter_lists, load_document

    doc = load_document(PIPELINES / "euler.toml")
    checks = [e["id"] for lst in iter_lists(doc) for e in lst
              if str(e.get("tool", "")).startswith("check.")]
    assert checks
    edits = "".join(f'[[edit]]\nop = "remove"\ntarget = "{tid}"\n' for tid in checks)
    path = write("far.toml", f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n' + edits)
    rc, _out, err = cli(capsys, "run", path, "--set", "nx=8", "--set", f"U={speed}", "--set",
                        "t_end=0.005", "--set", "output_every=1", "--quiet", "--out",
                        tmp_path / "out")
    assert rc == 0, err
    with xr.open_dataset(tmp_path / "out" / "particles.nc") as ds:
        assert ds.sizes["time"] == 5
        far = np.abs(ds["y"].values[-1])
        assert np.nanmin(far) > 1e9 or not np.isfinite(far).all()
    assert series(tmp_path / "out" / "series.nc")["step"].tolist() == [0, 1, 2, 3, 4]
