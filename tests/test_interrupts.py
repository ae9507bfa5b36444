"""Ctrl-C at any moment, with empty caches (every new user's first run), and the compile
notice that is printed when, and only when, numba compiles.

Each run is a real ``pipesph`` process with a fresh ``NUMBA_CACHE_DIR`` and
``PIPESPH_CACHE_DIR``: signalled at 0.5, 1.5, 3 and 6 s after start it covers the imports,
the checks, numba compiling the first step and (with warm caches) the time loop.
"""
from __future__ import annotations

import json
import signal
import time

import pytest
import xarray as xr
from cli_processes import finish, start
from conftest import PIPELINES

pytestmark = pytest.mark.slow

MIDPOINT = PIPELINES / "implicit_midpoint.toml"
NOTICE = "pipesph: compiling kernels"


def _cold_env(folder):
    return {"NUMBA_CACHE_DIR": str(folder / "numba"), "PIPESPH_CACHE_DIR": str(folder / "pipesph")}


def _interrupt_after(delay, args, env):
    proc = start(*args, env=env)
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rc, out, err = finish(proc, timeout=60)
    return rc, time.monotonic() - sent, out, err


@pytest.mark.parametrize("delay", [0.5, 1.5, 3.0, 6.0])
def test_ctrl_c_with_empty_caches_stops_within_two_seconds(tmp_path, delay):
    out = tmp_path / "run"
    rc, took, stdout, err = _interrupt_after(
        delay, ["run", MIDPOINT, "--out", out, "-q"], _cold_env(tmp_path))
    assert rc == 4, err
    assert took < 2.0, f"took {took:.2f} s to stop after SIGINT at {delay} s"
    assert "Traceback" not in err and "interrupted" in err, err
    assert "done" not in (stdout + err).split("interrupted")[-1]  # never "done" after SIGINT
    assert not (out / ".pipesph.lock").exists(), "the folder's lock file was left behind"
    if (out / "run.json").exists():  # past the checks: the record says so, files readable
        record = json.loads((out / "run.json").read_text())
        assert record["status"] == "interrupted" and record["exit_code"] == 4
        for name in ("series.nc", "particles.nc"):
            if (out / name).exists():
                xr.open_dataset(out / name).close()


@pytest.fixture(scope="module")
def warmed(tmp_path_factory):
    """Caches filled by one cold run (its stderr kept: the compile notice)."""
    folder = tmp_path_factory.mktemp("caches")
    env = _cold_env(folder)
    rc, _out, err = finish(start(*TINY, "--out", folder / "cold", env=env), timeout=300)
    assert rc == 0, err
    return env, err, folder


TINY = ["run", PIPELINES / "heun.toml", "--set", "nx=8", "--set", "t_end=0.00125"]


def test_compile_notice_on_a_cold_cache_only_and_a_prompt_warm_start(warmed):
    env, cold_err, folder = warmed
    assert cold_err.count(NOTICE) == 1, cold_err  # cold: said once
    began = time.monotonic()
    rc, out, err = finish(start(*TINY, "--out", folder / "warm", env=env), timeout=120)
    assert rc == 0, err
    assert NOTICE not in err, err  # warm: nothing is compiled, nothing is said
    assert out.startswith("done: 1 steps"), out
    assert time.monotonic() - began < 30  # loose: a warm start is seconds, a cold one ~30 s


def test_ctrl_c_in_the_time_loop_stops_at_the_end_of_a_step(warmed, tmp_path):
    """Warm caches: the signal is a stop request; a checkpoint is written and the summary
    says "stopped", never "done"."""
    env = warmed[0]
    out = tmp_path / "long"
    proc = start("run", PIPELINES / "heun.toml", "--set", "nx=24", "--set", "t_end=10",
                 "--out", out, env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "series.nc").exists():
        time.sleep(0.1)
    time.sleep(1.0)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rc, stdout, err = finish(proc, timeout=60)
    assert rc == 4 and time.monotonic() - sent < 2.0, err
    assert stdout.startswith("stopped by SIGINT"), stdout
    assert "done" not in stdout and "checkpoint written" in err, err
    bar = [seg for seg in err.replace("\n", "\r").split("\r") if "step " in seg]
    assert bar and "stopped by SIGINT" in bar[-1], bar[-3:]  # the bar's last line says so
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "interrupted" and record["steps"] > 0
