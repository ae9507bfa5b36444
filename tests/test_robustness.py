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
    # bug: what the package does wrong          (marks the case xfail(strict) until fixed)

Most cases run in-process through ``pipesph.cli.main`` (imports cost seconds per process);
a handful run as real subprocesses to prove exit codes and the absence of tracebacks end to
end. The run-based tests start their subprocesses concurrently where they can.
"""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr

from conftest import PIPELINES, ROOT
from pipesph.cli import main

BAD = Path(__file__).resolve().parent / "bad_inputs"
FIXTURES = sorted(BAD.glob("*.toml"))
PY = sys.executable


# --- helpers ---------------------------------------------------------------------------------

def header(path: Path) -> dict:
    """The ``# key: value`` lines at the top of a bad-input file."""
    meta = {"expect": [], "args": [], "bug": None}
    for line in path.read_text().splitlines():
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


def cli(capsys, *args):
    """Run ``pipesph ARGS`` in-process; (exit status, stdout, stderr)."""
    capsys.readouterr()
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def start(*args, env=None, cwd=ROOT, **kw) -> subprocess.Popen:
    """``python -m pipesph.cli ARGS`` in a subprocess (text pipes)."""
    full_env = dict(os.environ, **(env or {}))
    return subprocess.Popen([PY, "-m", "pipesph.cli", *map(str, args)], cwd=cwd, env=full_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def finish(proc: subprocess.Popen, timeout=300) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{proc.args} did not finish within {timeout} s:\n{err[-2000:]}")
    return proc.returncode, out, err


def n_records(path: Path) -> int:
    """Records of a classic / 64-bit-offset NetCDF file, from its header (safe while written)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return 0
    if len(head) < 8 or head[:3] != b"CDF":
        return 0
    n = int.from_bytes(head[4:8], "big")
    return 0 if n == 0xFFFFFFFF else n


def checkpoint_step(path: Path) -> int:
    try:
        with h5py.File(path, "r") as f:
            return int(f["scalars"].attrs["step"])
    except (OSError, KeyError):
        return -1


def wait_until(proc: subprocess.Popen, ready, timeout=300.0, what="") -> None:
    """Poll ``ready()`` while ``proc`` runs; fail if it ends first or takes too long."""
    t0 = time.monotonic()
    while not ready():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended (status {proc.returncode}) before {what}; make it "
                        f"longer:\n{err[-2000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            proc.communicate()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


def series(path: Path) -> dict[str, np.ndarray]:
    with xr.open_dataset(path) as ds:
        data = {name: ds[name].values.copy() for name in ds.variables}
    return data


def checkpoint_arrays(path: Path) -> tuple[dict, dict]:
    with h5py.File(path, "r") as f:
        fields = {name: ds[()] for name, ds in f["fields"].items()}
        scalars = dict(f["scalars"].attrs.items())
    return fields, scalars


def assert_same_series(a: dict, b: dict, label: str) -> None:
    assert sorted(a) == sorted(b), label
    for name in a:
        assert a[name].shape == b[name].shape, f"{label}: {name} {a[name].shape} vs {b[name].shape}"
        assert np.array_equal(a[name], b[name], equal_nan=True), f"{label}: {name} differs"


def assert_same_checkpoint(path_a: Path, path_b: Path) -> None:
    fa, sa = checkpoint_arrays(path_a)
    fb, sb = checkpoint_arrays(path_b)
    assert sorted(fa) == sorted(fb)
    for name in fa:
        assert fa[name].dtype == fb[name].dtype, name
        assert fa[name].tobytes() == fb[name].tobytes(), f"field {name!r} is not bit-for-bit equal"
    for name in ("t", "dt", "step", "E_total", "E_k"):
        if name in sa:
            assert sa[name] == sb[name], name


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
        assert len(path.read_text()) < 1500, f"{path.name}: keep bad inputs small"


@pytest.mark.parametrize("path", _fixture_params())
def test_bad_pipeline_is_refused(path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    meta = header(path)
    rc, out, err = cli(capsys, "check", path.relative_to(ROOT), *meta["args"])
    assert "OK" not in out
    # the message names the file holding the mistake (this one; for an extend cycle, one of
    # the files of the cycle, both of which are named in the chain)
    assert_refused(rc, err, meta["expect"], names=path.name)


NONFINITE = ("non-finite numbers are accepted as parameter values (TOML nan/inf, --set "
             "t_end=nan); params._coerce / loader.apply_overrides should refuse them")

SET_CASES = [
    # (pipeline, --set values, expected fragments, bug or None)
    ("euler.toml", ["nx=0"], ["tool 'setup.case'", "key 'nx'", "expected a value >= 4", "$nx"], None),
    ("euler.toml", ["nx=-3"], ["key 'nx'", "expected a value >= 4", "got -3"], None),
    ("tgv_euler.toml", ["nx=4"], ["key 'nx'", "expected a value >= 8", "got 4"], None),
    ("euler.toml", ["nx=16.5"], ["key '--set nx'", "expected an integer", "16.5"], None),
    ("euler.toml", ["nx=sixteen"], ["key '--set nx'", "expected an integer", "'sixteen'"], None),
    ("euler.toml", ["nx=[16, 16]"], ["key '--set nx'", "expected an integer"], None),
    ("euler.toml", ["courant=abc"], ["key '--set courant'", "expected a number", "'abc'"], None),
    ("heun.toml", ["courant=0"], ["tool 'dt'", "key 'courant'", "expected a value > 0", "$courant"], None),
    ("euler.toml", ["courant=-1"], ["tool 'dt'", "key 'courant'", "expected a value > 0"], None),
    ("implicit_midpoint.toml", ["iterations=0"], ["key 'count'", "expected a value >= 1", "$iterations"], None),
    ("implicit_midpoint.toml", ["tolerance=-1e-6"], ["key 'tolerance'", "expected a value >= 0"], None),
    ("implicit_midpoint.toml", ["tolerance=\"tight\""], ["key '--set tolerance'", "expected a number"], None),
    ("implicit_midpoint.toml", ["solver=newton"], ["key 'solver'", "expected one of", "'newton'"], None),
    ("euler.toml", ["h_over_dx=100"], ["tool 'kernel'", "key 'h_over_dx'", "expected a value in [0.5, 8.0]"], None),
    ("euler.toml", ["h_over_dx=0.2"], ["tool 'kernel'", "key 'h_over_dx'", "expected a value in [0.5, 8.0]"], None),
    ("euler.toml", ["Courant=0.5"], ["key '--set Courant'", "unknown parameter", "did you mean 'courant'"], None),
    ("euler.toml", ["nx"], ["--set expects NAME=VALUE", "'nx'"], None),
    ("euler.toml", ["analysis=1"], ["key '--set analysis'", "expected true or false"], None),
    ("euler.toml", ["precision=float16"], ["key 'pipeline.precision'", "'float16'"], None),
    ("euler.toml", ["precision=64"], ["key '--set precision'", "expected a string"], None),
    ("euler.toml", ["kernel=gauss"], ["tool 'kernel'", "unknown kernel 'gauss'"], None),
    ("euler.toml", ["t_end=0"], ["tool 'time'", "t_end > 0 or steps > 0"], None),
    ("tgv_euler.toml", ["Re=0"], ["key 'parameters.nu'", "division by zero"], None),
    ("euler.toml", ["output_every=0"], ["key 'every'", "expected a value >= 1"], None),
    ("euler.toml", ["t_end=nan"], ["t_end", "finite"], NONFINITE),
    ("euler.toml", ["c0=inf"], ["c0", "finite"], NONFINITE),
]


@pytest.mark.parametrize(
    "pipeline, sets, fragments",
    [pytest.param(p, s, f, marks=[pytest.mark.xfail(reason=bug, strict=True)] if bug else [],
                  id=f"{Path(p).stem}:{' '.join(s)}") for p, s, f, bug in SET_CASES])
def test_bad_set_value_is_refused(pipeline, sets, fragments, capsys):
    args = ["check", PIPELINES / pipeline] + [a for s in sets for a in ("--set", s)]
    rc, out, err = cli(capsys, *args)
    assert_refused(rc, err, fragments)


def test_unwritable_output_directory_is_refused(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    rc, out, err = cli(capsys, "run", PIPELINES / "euler.toml", "--set", "nx=8", "--quiet",
                       "--out", blocker / "run")
    assert_refused(rc, err, ["key '--out'", "output directory", "cannot be written",
                             str(blocker / "run")])
    rc, out, err = cli(capsys, "run", PIPELINES / "euler.toml", "--quiet", "--out", blocker)
    assert_refused(rc, err, ["key '--out'", "cannot be written"])


def test_resume_without_or_with_a_broken_checkpoint_is_refused(capsys, tmp_path):
    rc, out, err = cli(capsys, "resume", tmp_path, "--quiet")
    assert_refused(rc, err, ["no checkpoint", "checkpoint.h5"])
    (tmp_path / "checkpoint.h5").write_bytes(b"\x89HDF\r\n\x1a\n garbage, not a checkpoint")
    rc, out, err = cli(capsys, "resume", tmp_path, "--quiet")
    assert_refused(rc, err, ["unreadable checkpoint", "checkpoint.h5"])
    with h5py.File(tmp_path / "checkpoint.h5", "w") as f:  # valid HDF5, wrong content
        f.attrs["format_version"] = 1
    rc, out, err = cli(capsys, "resume", tmp_path, "--quiet")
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
@pytest.mark.xfail(reason=EXPRESSION_ERRORS, strict=True)
def test_expression_math_errors_are_input_errors(expr, fragment, capsys, write):
    path = write("expr.toml", f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n'
                              f'[parameters]\nnu = "{expr}"\n')
    rc, out, err = cli(capsys, "check", path)
    assert_refused(rc, err, ["parameters.nu", fragment], names="expr.toml")


@pytest.mark.xfail(reason="'= 10 ** 10 ** 10' is evaluated as a Python integer power: check "
                          "hangs for hours and eats memory; evaluate() should bound ** operands "
                          "(pipesph/engine/expressions.py)", strict=True)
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
        out, err = proc.communicate(timeout=8)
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
    "import_fails": ("""
        import pipesph_no_such_dependency  # noqa: F401
        """, ["plugin 'fake_import_fails'", "failed to load", "pipesph_no_such_dependency"]),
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
    rc, out, err = finish(start("check", PIPELINES / "euler.toml", env=env), timeout=180)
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
        rc, out, err = cli(capsys, "check", PIPELINES / "euler.toml")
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
    for proc, (args, fragments) in zip(procs, cases):
        rc, out, err = finish(proc, timeout=180)
        assert_refused(rc, err, fragments)
    rc, out, err = finish(debug, timeout=180)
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
        text = base + f'[[edit]]\nop = "set"\ntarget = "snapshots"\nparams = {{ enabled = "= {code}" }}\n'
    elif where == "set-string":
        text, extra = base, ["--set", f"kernel== {code}"]
    else:
        text = base + f'[parameters]\nkernel = "{code}"\n'
    path = tmp_path / "evil.toml"
    path.write_text(text)
    rc, out, err = cli(capsys, "run", path, "--quiet", "--set", "nx=8", *extra, "--out",
                       tmp_path / "out")
    assert rc == 2, err
    assert "Traceback" not in err and "internal error" not in err
    assert not marker.exists()


def test_only_installed_tools_can_be_named(capsys, write):
    for name in ("os.system", "builtins.eval", "pipesph.engine.loader.read_toml",
                 "pipesph.tools.eos:LinearEOS", "__import__"):
        path = write("t.toml", f'[pipeline]\nextend = "{PIPELINES / "euler.toml"}"\n'
                               f'[[edit]]\nop = "replace"\ntarget = "eos"\n'
                               f'  [[edit.tools]]\n  id = "eos"\n  tool = "{name}"\n')
        rc, out, err = cli(capsys, "check", path)
        assert_refused(rc, err, [f"unknown tool {name!r}", "key 'tool'"], names="t.toml")
