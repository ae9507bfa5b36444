"""Unit tests of the control blocks (sequence, loop.time, loop.iterate, loop.while,
loop.every), built as
small trees with ``make_tool(..., body=[...])`` and run through ``pipesph.testing.run_tool``.
Bodies use ``time.advance`` and tiny recording tools defined here (not registered).
"""
from __future__ import annotations

import pytest

from pipesph import Scalar, Tool
from pipesph.testing import context, make_state, make_tool, run_tool

tool = pytest.mark.tool


class Record(Tool):
    """Appends (label, value of the scalar ``watch``) to the list ``log`` when run."""

    name = "test.record"

    def __init__(self, id, params=None, context=None, *, label="", watch=None, log=None):
        super().__init__(id, params, context)
        self.label, self.watch, self.log = label, watch, log if log is not None else []

    def inputs(self):
        return (Scalar(self.watch, dtype="int64"),) if self.watch else ()

    def run(self, a):
        self.log.append((self.label, a[self.watch] if self.watch else None))


class CountDown(Tool):
    """n -= 1; more = n > 0; stop once n hits ``stop_at`` (sets ``done``)."""

    name = "test.count_down"
    reads = (Scalar("n", dtype="int64"),)
    writes = (Scalar("n", dtype="int64"), Scalar("more", dtype="bool"),
              Scalar("done", dtype="bool"))
    stop_at = 0

    def run(self, a):
        a["n"] = a["n"] - 1
        a["more"] = a["n"] > 0
        a["done"] = a["n"] <= self.stop_at


class ObserverRecord(Record):
    """A Record that is an observer (like the energies and the writers)."""

    name = "test.observer_record"
    observer = True


def recorder(label, log, watch=None, ctx=None, cls=Record):
    return cls(label, {}, ctx or context(), label=label, watch=watch, log=log)


def time_loop(ctx, **params):
    """A ``loop.time`` whose body is one ``time.advance``."""
    return make_tool("loop.time", ctx, body=[make_tool("time.advance", ctx)], **params)


def run_time_loop(st, **params) -> dict:
    """Run :func:`time_loop` with ``params`` on the state ``st``; its scalars."""
    ctx = context()
    run_tool(time_loop(ctx, **params), st, ctx)
    return st.scalars


def count_down(stop_at=0, ctx=None):
    t = CountDown("count", {}, ctx or context())
    t.stop_at = stop_at
    return t


# ----------------------------------------------------------------------------------------
@tool("sequence")
def test_sequence_runs_its_body_once_in_order():
    log = []
    ctx = context()
    seq = make_tool("sequence", ctx, body=[recorder(x, log, ctx=ctx) for x in "abc"])
    run_tool(seq, make_state(), ctx)
    assert [x for x, _ in log] == ["a", "b", "c"]
    run_tool(make_tool("sequence", ctx, body=[]), make_state(), ctx)  # an empty body is fine


@tool("loop.time", "time.advance")
def test_time_loop_counts_steps():
    scalars = run_time_loop(make_state(scalars={"dt": 0.01}), steps=7)
    assert scalars["step"] == 7  # t and step start at 0 when nothing set them
    assert scalars["t"] == 7 * 0.01  # t = step dt, not a sum


@tool("loop.time", "time.advance")
def test_time_loop_stops_at_t_end_despite_round_off():
    """0.1 added ten times is 0.9999999999999999 < 1: the loop must still end at step 10."""
    st = make_state(scalars={"dt": 0.1})
    assert run_time_loop(st, t_end=1.0)["step"] == 10
    # a resumed loop continues from the state's t and step
    scalars = run_time_loop(st, t_end=1.5)
    assert scalars["step"] == 15 and scalars["t"] == 1.5


@tool("loop.time")
def test_time_loop_runs_observers_once_before_the_first_step():
    log = []
    ctx = context()
    body = [recorder("body", log, watch="step", ctx=ctx), make_tool("time.advance", ctx),
            recorder("observer", log, watch="step", ctx=ctx, cls=ObserverRecord)]
    loop = make_tool("loop.time", ctx, body=body, steps=3)
    st = make_state(scalars={"dt": 1.0})
    run_tool(loop, st, ctx)
    # the observer also records the initial state (step 0), then once after each step
    assert log == [("observer", 0), ("body", 0), ("observer", 1), ("body", 1),
                   ("observer", 2), ("body", 2), ("observer", 3)]


@tool("loop.time")
def test_time_loop_stops_cleanly_on_request():
    st = make_state(scalars={"dt": 0.5})
    st.stop_requested = "SIGINT"  # as the signal handler does
    # the step in progress completes, then the loop ends
    assert run_time_loop(st, steps=100)["step"] == 1


@tool("loop.time")
def test_time_loop_needs_a_limit_and_a_body_that_advances():
    ctx = context()
    with pytest.raises(ValueError, match="t_end"):
        time_loop(ctx)
    loop = time_loop(ctx, steps=2)
    assert loop.check_body({"t", "step", "r", "u", "rho"}) is None
    problem = loop.check_body({"t", "step"})
    assert "'r'" in problem and "'u'" in problem and "'rho'" in problem
    loop = time_loop(ctx, steps=2, advances=["t", "step"])
    assert loop.check_body({"t", "step"}) is None


@tool("loop.iterate")
def test_iterate_runs_count_times_with_the_counter():
    log = []
    ctx = context()
    loop = make_tool("loop.iterate", ctx, body=[recorder("m", log, watch="m", ctx=ctx)],
                     count=4, counter="m")
    st = make_state()
    run_tool(loop, st, ctx)
    assert [m for _, m in log] == [0, 1, 2, 3]  # the index inside the body
    assert st.scalars["m"] == 4  # the number of iterations done, after the loop


@tool("loop.iterate")
def test_iterate_stops_early_when_until_becomes_true():
    ctx = context()
    loop = make_tool("loop.iterate", ctx, body=[count_down(stop_at=7, ctx=ctx)], count=10,
                     until="done")
    st = make_state(scalars={"n": 10})
    run_tool(loop, st, ctx)
    assert st.scalars["n"] == 7 and st.scalars["iteration"] == 3
    assert loop.check_body({"done"}) is None
    assert "never writes" in loop.check_body(set())


@tool("loop.while")
def test_while_runs_while_the_condition_holds():
    ctx = context()
    loop = make_tool("loop.while", ctx, body=[count_down(ctx=ctx)], condition="more")
    st = make_state(scalars={"n": 5, "more": True})
    run_tool(loop, st, ctx)
    assert st.scalars["n"] == 0 and st.scalars["more"] is False
    st = make_state(scalars={"n": 5, "more": False})
    run_tool(loop, st, ctx)
    assert st.scalars["n"] == 5  # tested before the first iteration
    assert loop.check_body({"more"}) is None
    assert "never writes 'more'" in loop.check_body({"n"})


@tool("loop.while")
def test_while_refuses_to_run_past_max_iterations():
    ctx = context()
    loop = make_tool("loop.while", ctx, body=[count_down(ctx=ctx)], condition="more",
                     max_iterations=3)
    st = make_state(scalars={"n": 3, "more": True})
    run_tool(loop, st, ctx)  # exactly 3 iterations are allowed
    assert st.scalars["n"] == 0
    st = make_state(scalars={"n": 10, "more": True})
    with pytest.raises(Exception, match="still true after 3 iterations"):
        run_tool(loop, st, ctx)
    assert st.scalars["n"] == 7


@tool("loop.every")
def test_every_runs_its_body_at_the_multiples_of_every_only():
    log = []
    ctx = context()
    block = make_tool("loop.every", ctx, body=[recorder("b", log, watch="step", ctx=ctx)],
                      every=3)
    for step in range(1, 10):
        run_tool(block, make_state(scalars={"step": step}), ctx)
    assert [s for _, s in log] == [3, 6, 9]
