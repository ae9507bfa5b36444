"""The record of a run: ``run.json`` (status, times, steps, evaluations, invocations), the
provenance written beside the outputs, and the result a run returns."""
from __future__ import annotations

import json
import math
import platform
import shlex
import subprocess
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..engine import interrupts
from ..engine.build import Pipeline
from ..engine.loader import resolved_document
from ..engine.runner import Executor
from ..engine.state import State
from .folders import SUMMARY_NAME, now, write_atomic

SUMMARY_FORMAT = 1
STATUS_EXIT = {"finished": 0, "interrupted": 4, "diverged": 3, "failed": 1}


@lru_cache(maxsize=1)
def source_revision() -> str:
    """The git commit pipesph runs from, ``"<sha>+dirty"`` with uncommitted changes to
    tracked files, or ``""`` where the package is not in a git checkout (a wheel install)."""
    where = Path(__file__).resolve().parent

    def git(*args):
        return subprocess.run(["git", "-C", str(where), *args], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
    try:
        sha = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return ""
    return sha + ("+dirty" if dirty else "")


def versions(registry=None) -> dict:
    import numba
    import numpy

    from .. import __version__

    out = {"pipesph": __version__, "python": platform.python_version(),
           "numpy": numpy.__version__, "numba": numba.__version__,
           "numba_threads": int(numba.get_num_threads())}
    if source_revision():
        out["source"] = source_revision()
    if registry is not None:
        out["plugins"] = {name: version for name, version in registry.plugins}
    return out


def history_entry(action: str, overrides: dict, command: str, **extra) -> dict:
    entry = {"action": action, "time": now(), "command": command,
             "overrides": dict(overrides or {})}
    entry.update(extra)
    entry.update({k: v for k, v in versions().items()})
    return entry


def provenance(pipeline: Pipeline, history: list | None = None) -> dict:
    """The resolved pipeline plus versions, as written next to a run's outputs.

    ``[provenance]`` holds the first run's sources, modifiers, overrides and versions and
    ``history``: one entry per invocation (``run``, then each ``resume``) with its time,
    command, overrides and versions.
    """
    reg = pipeline.context.registry
    v = versions(reg)
    overrides = {k: val for k, val in pipeline.document.get("overrides", {}).items()}
    prov = {
        "created": now(),
        "sources": list(pipeline.document["sources"]),
        "modifiers": list(pipeline.document.get("modifiers", [])),
        "overrides": overrides,
        "python": v["python"],
        "numpy": v["numpy"],
        "numba": v["numba"],
        "numba_threads": v["numba_threads"],
        "plugins": v["plugins"],
    }
    prov["history"] = list(history) if history is not None else [
        history_entry("run", overrides, "")]
    return {"provenance": prov, **resolved_document(pipeline.document)}

# --- results and the run summary ----------------------------------------------------------------

@dataclass
class RunResult:
    pipeline: Pipeline
    state: State
    executor: Executor
    out_dir: Path
    wall_seconds: float
    start_step: int = 0  # the step this invocation started from (a resume's checkpoint)
    start_t: float = 0.0
    resumed: bool = False

    @property
    def steps(self) -> int:
        """Steps computed by this invocation (not counting those before a resume)."""
        return int(self.state.scalars.get("step", 0)) - self.start_step

    def summary(self) -> str:
        s = self.state.scalars
        steps, step = self.steps, int(s.get("step", 0))
        stop = self.state.stop_requested
        if steps <= 0 and not stop:
            return (f"nothing to do: the run is at step {step}, t = {s.get('t', 0.0):.6g} s, "
                    f"its end; {self.state.n} particles; outputs in {self.out_dir}")
        span = f" (steps {self.start_step} to {step})" if self.resumed else ""
        rate = steps / self.wall_seconds if self.wall_seconds > 0 else float("nan")
        head = f"stopped by {stop}" if stop else "done"
        return (f"{head}: {steps} steps{span} to t = {s.get('t', 0.0):.6g} s with "
                f"{self.state.n} particles in {self.wall_seconds:.2f} s ({rate:.3g} steps/s, "
                f"{rate * self.state.n:.3g} particle-steps/s); outputs in {self.out_dir}")

    def profile_table(self) -> str:
        rows = self.executor.profile()
        total = sum(r[2] for r in rows) or 1.0
        lines = [f"{'tool id':44s} {'calls':>8s} {'seconds':>9s} {'share':>6s}"]
        lines += [f"{tid:44s} {calls:8d} {sec:9.3f} {100 * sec / total:5.1f}%"
                  for tid, calls, sec in rows]
        return "\n".join(lines)


def read_summary(run_dir) -> dict | None:
    """``run.json`` of a run folder (None if missing or unreadable).

    Keys: ``status`` (``running``, ``finished``, ``diverged``, ``interrupted``, ``failed``;
    an invocation that was killed is marked ``killed`` by the next resume),
    ``exit_code``, ``message``, ``pipeline``, ``command`` (of the first invocation),
    ``started``/``ended``, ``wall_s`` (all invocations), ``steps`` and ``t`` reached,
    ``t_end``, ``n_evals`` (the scheme's rate evaluations, analysis excluded),
    ``n_evals_analysis``, ``particles``, ``threads``, ``versions`` and ``invocations`` (one
    entry per run or resume: its command, times, ``wall_s``, ``from_step``, ``steps``,
    ``status``, ``exit_code``, threads and versions).
    """
    try:
        data = json.loads((Path(run_dir) / SUMMARY_NAME).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _finite(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


class RunRecord:
    """Keeps ``run.json`` up to date for one invocation (run or resume)."""

    def __init__(self, folder: Path, pipeline: Pipeline, command: str, action: str,
                 state: State, previous: dict | None):
        self.folder, self.pipeline, self.state = folder, pipeline, state
        self.previous = previous if previous and previous.get("format") == SUMMARY_FORMAT else None
        if self.previous:  # an invocation still "running" while we hold the lock was killed
            for inv in self.previous.get("invocations", []):
                if isinstance(inv, dict) and inv.get("status") == "running":
                    inv["status"] = "killed"
        self.t0 = time.perf_counter()
        self.invocation = {"action": action, "command": command, "started": now(),
                           "ended": None, "wall_s": 0.0,
                           "from_step": int(state.scalars.get("step", 0)), "steps": 0,
                           "status": "running", "exit_code": None,
                           "threads": versions()["numba_threads"],
                           "ranks": getattr(pipeline.context.comm, "size", 1),
                           "versions": versions(pipeline.context.registry)}
        self._evals0 = self._evals()

    def _evals(self) -> tuple[int, int]:
        s = self.state.scalars
        total, analysis = int(s.get("rate_evaluations", 0)), int(s.get("analysis_evaluations", 0))
        return total - analysis, analysis

    def write(self, status: str, exit_code: int | None, message: str = "") -> None:
        s, inv = self.state.scalars, self.invocation
        inv["wall_s"] = round(time.perf_counter() - self.t0, 3)
        inv["steps"] = int(s.get("step", 0)) - inv["from_step"]
        inv["n_evals"] = self._evals()[0] - self._evals0[0]
        inv["status"], inv["exit_code"] = status, exit_code
        if status != "running":
            inv["ended"] = now()
        before = list(self.previous.get("invocations", [])) if self.previous else []
        invocations = before + [inv]
        loop = next((t for t in self.pipeline.walk() if getattr(t, "time_loop", False)), None)
        evals, analysis = self._evals()
        data = {
            "format": SUMMARY_FORMAT,
            "pipeline": self.pipeline.document["pipeline"].get("name", ""),
            "status": status,
            "exit_code": exit_code,
            "message": message,
            "command": invocations[0]["command"],
            "started": invocations[0]["started"],
            "ended": inv["ended"],
            "wall_s": round(sum(float(i.get("wall_s") or 0.0) for i in invocations), 3),
            "steps": int(s.get("step", 0)),
            "t": _finite(s.get("t", 0.0)),
            "t_end": _finite(getattr(loop, "t_end", None)),
            "n_evals": evals,
            "n_evals_analysis": analysis,
            "particles": int(self.state.n),
            "threads": inv["threads"],
            "ranks": inv.get("ranks", 1),
            "versions": inv["versions"],
            "out_dir": str(self.folder),
            "invocations": invocations,
        }
        write_atomic(self.folder / SUMMARY_NAME, json.dumps(data, indent=1) + "\n")


def command_text(command) -> str:
    if command is None:
        return ""
    return command if isinstance(command, str) else shlex.join(str(c) for c in command)


def final(record: RunRecord, status: str, code: int, message: str = "") -> None:
    with interrupts.deferred_signals():
        try:
            record.write(status, code, message)
        except OSError:  # the folder went away; the exit status still tells
            pass

