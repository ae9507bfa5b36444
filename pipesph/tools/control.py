"""Control blocks: sequences, the time loop, fixed-count and while loops, and time advance."""
from __future__ import annotations

import math
import sys
import time

from ..engine.tool import Block, Tool, walk
from ..engine.tool_parameters import Param, at_least
from ..engine.variables import Scalar

#: where the current stretch of constant dt began (t, step): t = t0 + (step - s0) dt
T_ORIGIN = Scalar("_t_origin", units="s", doc="time at which the current constant dt began",
                  dtype="float64")
STEP_ORIGIN = Scalar("_step_origin", units="1", doc="step at which the current constant dt "
                     "began", dtype="int64")
#: the dt a step had before the loop shortened it to land on a time, and the shortened dt
#: (NaN: the last step was not shortened); the next step goes back to the nominal dt
DT_NOMINAL = Scalar("_dt_nominal", units="s", doc="dt before the loop shortened the step",
                    dtype="float64")
DT_LANDING = Scalar("_dt_landing", units="s", doc="the shortened dt (NaN: none)",
                    dtype="float64")


def advanced_time(t: float, dt: float, step: int, t0: float = 0.0, s0: int = 0
                  ) -> tuple[float, float, int]:
    """The time after one step of ``dt`` from ``(t, step)``, and the new origin ``(t0, s0)``.

    While the run steps at a constant dt from its origin (``t == t0 + (step - s0) * dt``; the
    origin is t = 0, step 0 unless the dt changed), the new time is ``t0 + (step + 1 - s0) *
    dt``: computed from the step count, not accumulated, so times are exact multiples of dt
    (``0.05``, not ``0.05000000000000003``). Otherwise (a shortened last step, a dt that
    changed) it is ``t + dt``, which becomes the new origin. Depends only on its arguments,
    which the state holds, so a resumed run computes the same times as an uninterrupted one.
    """
    if t == t0 + (step - s0) * dt:
        return t0 + (step + 1 - s0) * dt, t0, s0
    t_new = t + dt
    return t_new, t_new, step + 1


def landing_times(tool) -> tuple[float, ...]:
    """The times [s] a tool asks the time loop to land on exactly (its ``landing_times()``,
    e.g. a writer's ``times``); none for other tools."""
    method = getattr(tool, "landing_times", None)
    return tuple(method()) if callable(method) else ()


class TimeLoop(Block):
    """Repeat the body (one time step) until ``t_end`` or ``steps``; the body must advance t.

    Sets ``t = 0`` and ``step = 0`` if no tool set them before. Observers in the body
    (energies, writers) also run once before the first step. The run lands exactly on
    ``t_end`` and on every time a tool of the body asks for (a writer's ``times``): the step
    that would pass such a time is shortened to end on it (a step ending within 1e-6 dt of it
    is adjusted to it), and the next step goes back to the nominal dt. ``time.advance``
    computes ``t = t0 + (step - s0) dt`` while dt is constant since (t0, s0), so times are
    exact, not accumulated sums. Shows a progress bar (simulated time, steps/s of this run,
    ETA) unless the run is quiet or has nothing left to do, and stops cleanly at the end of a
    step on SIGINT/SIGTERM.
    """

    name = "loop.time"
    time_loop = True
    writes = ("t", "step", "dt", T_ORIGIN, STEP_ORIGIN, DT_NOMINAL, DT_LANDING)
    reads = ("dt",)
    t_end = Param(float, 0.0, units="s", doc="end time (0: no time limit); the last step "
                                             "lands on it exactly")
    steps = Param(int, 0, doc="maximum number of steps (0: no step limit)", check=at_least(0))
    advances = Param(list, ["r", "u", "rho", "t", "step"], item_type=str,
                     doc="names the body must write, so the next step reads fresh values")

    def validate(self):
        if self.t_end <= 0 and self.steps <= 0:
            raise ValueError("expected t_end > 0 or steps > 0 (key 't_end' / 'steps')")

    def check_body(self, written):
        missing = [name for name in self.advances if name not in written]
        if missing:
            return (f"the time-loop body never writes {', '.join(map(repr, missing))}: each step "
                    "must update what the next step reads (is an integrator or the "
                    "'time.advance' tool missing?)")
        return None

    def landings(self) -> list[float]:
        """Every time [s] the run lands on exactly, sorted: t_end and the body's requests."""
        times = {t for tool in walk(self) if tool is not self for t in landing_times(tool)}
        if self.t_end > 0:
            times = {t for t in times if t < self.t_end} | {self.t_end}
        return sorted(times)

    def run_block(self, access, run_body):
        if not access.has("t"):
            access["t"] = 0.0
        if not access.has("step"):
            access["step"] = 0
        if access["step"] == 0:
            for tool in self.body:
                if tool.observer:
                    access.execute(tool)
        landings = self.landings()
        bar = _progress(self, access)
        step_start, wall0 = access["step"], time.perf_counter()
        try:
            while not self._done(access):
                nominal = access["dt"]
                if nominal == access.get("_dt_landing", math.nan):  # nobody set a new dt
                    nominal = access["_dt_nominal"]
                dt = self.step_dt(access["t"], nominal, access["step"],
                                  access.get("_t_origin", 0.0), access.get("_step_origin", 0),
                                  landings)
                access["_dt_nominal"] = nominal
                access["_dt_landing"] = dt if dt != nominal else math.nan
                access["dt"] = dt
                run_body()
                if bar is not None:
                    done = access["step"] - step_start
                    rate = done / max(time.perf_counter() - wall0, 1e-9)
                    bar.set_postfix_str(f"step {access['step']}, {rate:.3g} steps/s",
                                        refresh=False)
                    t_now = access["t"] if bar.total is None else min(access["t"], bar.total)
                    bar.update(max(0.0, t_now - bar.n))
                if access.agree_stop():  # every process stops at the same step
                    break
        finally:
            if bar is not None:
                stopped = access.stop_requested
                if stopped or sys.exc_info()[0] is not None:  # the last line says so
                    why = f"stopped by {stopped}" if stopped else "stopped"
                    bar.set_postfix_str(f"step {access['step']}, {why}", refresh=True)
                bar.close()

    def step_dt(self, t: float, dt: float, step: int, t0: float = 0.0, s0: int = 0,
                landings=None) -> float:
        """The dt [s] of the next step: ``dt``, or what lands exactly on the first landing time
        after t (t_end without ``landings``), as ``time.advance`` computes the time (see
        :func:`advanced_time`)."""
        if landings is None:
            landings = [self.t_end] if self.t_end > 0 else []
        target = next((x for x in landings if x > t), None)
        if target is None or not math.isfinite(dt) or dt <= 0:
            return dt
        nominal = advanced_time(t, dt, step, t0, s0)[0]
        if nominal == target or nominal < target - 1e-6 * dt:
            return dt
        last = target - t
        for _ in range(64):  # round-off: nudge by ulps until the advance lands on the target
            got = advanced_time(t, last, step, t0, s0)[0]
            if got == target:
                break
            last = math.nextafter(last, math.inf if got < target else -math.inf)
        return last

    def _done(self, access) -> bool:
        if self.steps and access["step"] >= self.steps:
            return True
        if self.t_end > 0:
            return access["t"] >= self.t_end - 1e-6 * abs(access["dt"])
        return False


def _progress(loop: TimeLoop, access):
    """A bar of simulated time from the state's t to t_end (None when quiet or done)."""
    if loop.context is None or loop.context.quiet or loop._done(access):
        return None
    from tqdm import tqdm

    t = float(access.get("t", 0.0))
    if loop.t_end > 0:
        return tqdm(total=loop.t_end, initial=t, unit="s", unit_scale=False,
                    dynamic_ncols=True, leave=True, mininterval=0.5,
                    bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} s "
                               "[{elapsed}<{remaining}{postfix}]")
    return tqdm(total=None, initial=t, unit="s", unit_scale=False, dynamic_ncols=True,
                leave=True, mininterval=0.5,
                bar_format="t={n:.4g} s [{elapsed}{postfix}]")


class AdvanceTime(Tool):
    """step += 1 and t += dt, computed as t = t0 + (step - s0) dt while dt is constant (exact
    multiples of dt, not an accumulated sum; see :func:`advanced_time`). Place it after the
    integrator's final update."""

    name = "time.advance"
    reads = ("t", "dt", "step")
    writes = ("t", "step", T_ORIGIN, STEP_ORIGIN)

    def run(self, access):
        step = access["step"]
        t, t0, s0 = advanced_time(access["t"], access["dt"], step,
                                  access.get("_t_origin", 0.0), access.get("_step_origin", 0))
        access["t"] = t
        access["step"] = step + 1
        access["_t_origin"] = t0
        access["_step_origin"] = s0


class Iterate(Block):
    """Run the body ``count`` times, or until the scalar named ``until`` becomes true.

    The scalar named ``counter`` holds the iteration index m = 0..count-1 inside the body and
    the number of iterations done after the loop.
    """

    name = "loop.iterate"
    count = Param(int, doc="maximum number of iterations", check=at_least(1))
    until = Param(str, "", doc="stop early once this scalar is true (empty: never)")
    counter = Param(str, "iteration", doc="scalar holding the iteration index")

    def outputs(self):
        return (Scalar(self.counter, units="1", doc="iteration index", dtype="int64"),)

    def after_body_inputs(self):
        return (Scalar(self.until, dtype="bool"),) if self.until else ()

    def check_body(self, written):
        if self.until and self.until not in written:
            return f"'until' names scalar {self.until!r}, which the body never writes"
        return None

    def run_block(self, access, run_body):
        done = 0
        for m in range(self.count):
            access[self.counter] = m
            run_body()
            done = m + 1
            if self.until and access[self.until]:
                break
        access[self.counter] = done


class Every(Block):
    """Run the body at the steps that are multiples of ``every`` (``step`` = 0 included
    where the block runs before the first step): a filter or a diagnostic every N steps."""

    name = "loop.every"
    every = Param(int, doc="steps between runs of the body", check=at_least(1))

    def inputs(self):
        return (Scalar("step", units="1", dtype="int64"),)

    def run_block(self, access, run_body):
        if int(access["step"]) % self.every == 0:
            run_body()


class While(Block):
    """Run the body while the scalar named ``condition`` is true (at most ``max_iterations``)."""

    name = "loop.while"
    condition = Param(str, doc="scalar tested before each iteration")
    max_iterations = Param(int, 1000, doc="cap; exceeding it is an error", check=at_least(1))

    def inputs(self):
        return (Scalar(self.condition),)

    def check_body(self, written):
        if self.condition not in written:
            return f"the body never writes {self.condition!r}: the loop would never end"
        return None

    def run_block(self, access, run_body):
        for _ in range(self.max_iterations):
            if not access[self.condition]:
                return
            run_body()
        if access[self.condition]:
            raise RuntimeError(f"loop {self.id!r}: {self.condition!r} still true after "
                               f"{self.max_iterations} iterations")

