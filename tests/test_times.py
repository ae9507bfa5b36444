"""Every time a user writes into a pipeline (``t_end``, a writer's ``times``) is a record of
series.nc and particles.nc exactly: ``ds.sel(time=t)`` finds it without ``method="nearest"``.

The time loop shortens the step that would pass such a time so that it ends on it, then goes
back to the nominal dt; ``time.advance`` counts the time from the last change of dt,
t = t0 + (step - s0) dt, so times after a landing are exact too, not accumulated sums.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from conftest import PIPELINES

from pipesph import Tool
from pipesph.api import run
from pipesph.engine.build import build_pipeline
from pipesph.engine.loader import load_document
from pipesph.engine.registry import get_registry
from pipesph.engine.runner import run_pipeline
from pipesph.testing import context, make_state, make_tool, run_tool

#: jets, explicit Euler, nx = 12: dt = Co dx / c0 = 0.5 (1/6) / 100 = 1/1200 s
JETS = {"nx": 12, "analysis": False, "output_every": 1000}
DT = 0.5 * (2.0 / 12) / 100.0


def times_modifier(write, times: list[float]) -> str:
    """A modifier that asks both writers of the jets pipeline for records at ``times``."""
    edits = "".join(f'[[edit]]\nop = "set"\ntarget = "{target}"\nparams = {{ times = {times} }}\n'
                    for target in ("series", "snapshots"))
    return str(write("times.toml", '[pipeline]\ndescription = "records at given times"\n'
                     + edits))


def records(out, name: str) -> xr.Dataset:
    with xr.open_dataset(out / name) as ds:
        return ds.load()


def assert_found(ds: xr.Dataset, times) -> None:
    for t in times:
        got = ds.sel(time=t)  # exact: a KeyError if t is not a record
        assert float(got["time"]) == t


class Recorder(Tool):
    """Logs (t, dt) and asks the loop to land on ``at`` (the writers' protocol)."""

    name = "test.land_recorder"
    observer = True
    reads = ("t", "dt")

    def __init__(self, id, params=None, context=None, *, at=(), log=None):
        super().__init__(id, params, context)
        self.at, self.log = tuple(at), log

    def landing_times(self):
        return self.at

    def run(self, a):
        self.log.append((a["t"], a["dt"]))


@pytest.mark.tool("loop.time", "time.advance")
def test_the_loop_lands_on_requested_times_and_returns_to_the_nominal_dt():
    log = []
    ctx = context()
    body = [make_tool("time.advance", ctx), Recorder("rec", {}, ctx, at=(0.25, 0.5), log=log)]
    st = make_state(scalars={"dt": 0.1})
    run_tool(make_tool("loop.time", ctx, body=body, t_end=0.7), st, ctx)
    times = [t for t, _ in log]
    assert times[:4] == [0.0, 0.1, 0.2, 0.25]  # 0.1 and 0.2 as 1 x 0.1 and 2 x 0.1
    # then from each landing at the nominal dt, not summed
    assert times[4:] == [0.25 + 0.1, 0.25 + 2 * 0.1, 0.5, 0.5 + 0.1, 0.7]
    assert [dt for _, dt in log][1:] == pytest.approx([0.1, 0.1, 0.05, 0.1, 0.1, 0.05, 0.1,
                                                       0.1])
    assert st.scalars["dt"] == pytest.approx(0.1)  # the last step landed on t_end
    # a time reached by a whole number of steps shortens nothing
    log.clear()
    st = make_state(scalars={"dt": 0.125})
    body = [make_tool("time.advance", ctx), Recorder("rec", {}, ctx, at=(0.5,), log=log)]
    run_tool(make_tool("loop.time", ctx, body=body, steps=6), st, ctx)
    assert log == [(k * 0.125, 0.125) for k in range(7)]


def test_a_constant_dt_run_records_t_end_and_every_requested_time(tmp_path, write):
    """Times on the dt grid shorten no step; t_end = 0.005 is 6 dt but for round-off: the
    last step lands on it, a few ulps off dt."""
    t_end, times = 0.005, [3 * DT, 5 * DT]
    out = tmp_path / "run"
    run(PIPELINES / "euler.toml", {**JETS, "t_end": t_end}, out_dir=out,
        modifiers=[times_modifier(write, times)])
    series, particles = records(out, "series.nc"), records(out, "particles.nc")
    dt, step = series["dt"].values, series["step"].values
    assert np.all(dt[:-1] == DT) and dt[-1] == pytest.approx(DT, rel=1e-12)
    assert np.array_equal(series["time"].values[:-1], step[:-1] * DT)  # t = step dt, no sum
    assert_found(series, [0.0, *times, t_end])
    assert_found(particles, [0.0, *times, t_end])
    assert particles.sizes["time"] == 4


def test_a_run_whose_dt_varies_records_every_requested_time(tmp_path, write):
    """dt.courant's dt does not divide the requested times: the loop shortens a step to land
    on each, and counts the time from there."""
    t_end, times = 0.0047, [0.001, 0.0023, 0.0041]
    out = tmp_path / "run"
    run(PIPELINES / "euler.toml", {**JETS, "t_end": t_end}, out_dir=out,
        modifiers=[times_modifier(write, times)])
    series, particles = records(out, "series.nc"), records(out, "particles.nc")
    assert_found(series, [0.0, *times, t_end])
    assert_found(particles, [0.0, *times, t_end])
    assert particles.sizes["time"] == len(times) + 2
    t, dt, step = series["time"].values, series["dt"].values, series["step"].values
    assert len(set(dt)) > 1 and dt.max() == DT
    # after each landing the run steps from it at the nominal dt: t = t_k + (step - s_k) dt
    for t_k in times:
        k = int(np.flatnonzero(t == t_k)[0])
        after = (t > t_k) & (t < min([x for x in times + [t_end] if x > t_k]))
        assert np.array_equal(t[after], t_k + (step[after] - step[k]) * DT)


class VaryingDt(Tool):
    """dt of the next step = dt0 (1 + sin(step) / 4): a time step that changes every step."""

    name = "test.varying_dt"
    reads = ("step",)
    writes = ("dt",)

    def run(self, a):
        a["dt"] = DT * (1.0 + 0.25 * math.sin(a["step"]))


def test_a_dt_that_changes_every_step_still_lands_on_every_requested_time(tmp_path, write):
    t_end, times = 0.006, [0.001, 0.0023, 0.0041]
    modifier = times_modifier(write, times)
    vary = write("vary.toml", '[pipeline]\ndescription = "dt changes every step"\n[[edit]]\n'
                 'op = "insert_after"\ntarget = "checkpoint"\n  [[edit.tools]]\n'
                 '  id = "vary"\n  tool = "test.varying_dt"\n')
    doc = load_document(PIPELINES / "euler.toml", {**JETS, "t_end": t_end}, [modifier, str(vary)])
    out = tmp_path / "run"
    out.mkdir()
    run_pipeline(build_pipeline(doc, get_registry().with_tools(VaryingDt), out_dir=out))
    series, particles = records(out, "series.nc"), records(out, "particles.nc")
    assert len(set(series["dt"].values)) > 5
    assert_found(series, [0.0, *times, t_end])
    assert_found(particles, [0.0, *times, t_end])
