"""Running a pipeline in its folder: load, check, prepare the folder under its lock, run,
and keep ``run.json`` whatever happens (finished, diverged, failed, interrupted)."""
from __future__ import annotations

import contextlib
import time
from pathlib import Path

import tomli_w

from ..engine import interrupts
from ..engine.build import Pipeline, build_pipeline
from ..engine.errors import PipelineError, PipesphError, SimulationDiverged
from ..engine.loader import load_document
from ..engine.registry import get_registry
from ..engine.runner import run_pipeline
from ..engine.state import State
from .blas_threads import limit_blas_threads
from .folders import (
    RESOLVED_NAME,
    SUMMARY_NAME,
    FolderLock,
    default_out_dir,
    remove_files,
    run_files,
    write_atomic,
)
from .summary import (
    RunRecord,
    RunResult,
    command_text,
    final,
    history_entry,
    provenance,
    read_summary,
)


class RunInterrupted(PipesphError):
    """SIGINT/SIGTERM stopped a run before its time loop could stop it cleanly (start-up)."""

    exit_status = 4

    def __init__(self, message: str, out_dir: Path | None = None):
        super().__init__(message)
        self.out_dir = out_dir


# --- loading -----------------------------------------------------------------------------------

def load(path, overrides: dict | None = None, out_dir=None, quiet: bool = True,
         modifiers=()) -> Pipeline:
    """Read, compose and check a pipeline file (a path or ``MODULE:PATH``) with extra
    ``modifiers`` (as ``--with``); raises PipelineError on bad input."""
    doc = load_document(path, overrides, modifiers)
    return build_pipeline(doc, get_registry(), out_dir=out_dir, quiet=quiet)

def execute(pipeline: Pipeline, out: Path, state: State | None, *, resuming: bool,
             prepare, lock: FolderLock, command: str, action: str, notices) -> RunResult:
    """Prepare the folder (``prepare()``, under ``lock``), run, and keep run.json."""
    record = None
    comm = pipeline.context.comm
    writes_record = comm is None or comm.is_root  # rank 0 keeps the folder and run.json
    start_step = int(state.scalars.get("step", 0)) if state is not None else 0
    start_t = float(state.scalars.get("t", 0.0)) if state is not None else 0.0
    state = state if state is not None else State(ndim=pipeline.context.ndim,
                                                  real=pipeline.context.real)
    try:
        with interrupts.deferred_signals() as pending:
            previous = prepare()
            if writes_record:
                record = RunRecord(out, pipeline, command, action, state, previous)
                record.write("running", None)
        if pending:
            raise KeyboardInterrupt(pending[0])

        def last_words(name):  # the watchdog ends the process: run.json says so first,
            if record is not None:  # and the folder's lock file goes, as at any other end
                record.write("interrupted", 4, f"interrupted by {name} while compiling")
            if lock is not None:
                lock.release()
            return f"; continue with `pipesph resume {out}`"

        notice = notices if notices is not None else (lambda text: None)
        with interrupts.last_words(last_words), interrupts.compile_notice(notice):
            limit_blas_threads()
            start = time.perf_counter()
            state, executor = run_pipeline(pipeline, state, resume=resuming)
            wall = time.perf_counter() - start
            if record is not None:  # a distributed run: rank 0 now holds every particle
                record.state = state
        if record is not None and state.stop_requested:
            final(record, "interrupted", 4, f"stopped by {state.stop_requested}")
        elif record is not None:
            final(record, "finished", 0)
    except KeyboardInterrupt as exc:
        name = str(exc.args[0]) if exc.args else (state.stop_requested or "SIGINT")
        if record is not None:
            final(record, "interrupted", 4, f"interrupted by {name}")
            raise RunInterrupted(f"interrupted by {name} before the run could stop cleanly "
                                 f"(at step {int(state.scalars.get('step', 0))}); continue "
                                 f"with `pipesph resume {out}`", out) from None
        raise RunInterrupted(f"interrupted by {name}; nothing was written", None) from None
    except SimulationDiverged as exc:
        if record is not None:
            final(record, "diverged", exc.exit_status, str(exc))
        raise
    except PipesphError as exc:
        if record is not None:
            final(record, "failed", exc.exit_status, str(exc))
        raise
    except Exception as exc:
        if record is not None:
            final(record, "failed", 1, f"{type(exc).__name__}: {exc}")
        raise
    finally:
        with interrupts.deferred_signals():
            if lock is not None:
                lock.release()
    return RunResult(pipeline, state, executor, out, wall, start_step=start_step,
                     start_t=start_t, resumed=resuming)



def _world():
    """The communicator of an MPI job (None for a plain run; see pipesph.parallel.launch)."""
    from ..parallel.launch import world

    return world()


def make_distributed(pipeline: Pipeline, comm, quiet: bool) -> None:
    """One rank of an MPI job (``comm`` not None): place the parallel tools
    (:mod:`pipesph.parallel.distribute`); rank 0 alone shows the progress."""
    if comm is None:
        return
    from ..parallel.distribute import distribute

    pipeline.context.comm = comm
    distribute(pipeline)
    pipeline.context.quiet = quiet or not comm.is_root


def on_root(comm, work):
    """Run ``work()`` on rank 0 only (everything in a serial run); every rank raises the
    PipesphError it raised, so no rank goes on alone. Returns its value on rank 0, None on
    the others."""
    if comm is None:
        return work()
    error, value = None, None
    if comm.is_root:
        try:
            value = work()
        except PipesphError as exc:
            error = exc
    error = comm.bcast(error)
    if error is not None:
        raise error
    return value


def _claim_folder(out: Path, doc: dict, created: bool) -> FolderLock:
    """Create the output folder and take its lock (rank 0 of a distributed run)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PipelineError(f"output directory '{out}' cannot be written: {exc.strerror}",
                            file=doc["leaf"], key="--out") from None
    try:
        return FolderLock(out, doc["leaf"]).acquire()
    except PipelineError:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise


def run(path, overrides: dict | None = None, out_dir=None, quiet: bool = True,
        modifiers=(), *, overwrite: bool = False, command=None, notices=None) -> RunResult:
    """Load, check and run ``path`` (a file or ``MODULE:PATH``) with extra ``modifiers``;
    outputs (and the resolved pipeline, and run.json) go to ``out_dir`` (default
    :func:`default_out_dir`). A folder holding another run's outputs is refused unless
    ``overwrite``. ``notices(text)`` receives one-line notices (numba compiling)."""
    doc = load_document(path, overrides, modifiers)
    doc["pipeline"].setdefault("name", Path(str(path).split(":")[-1]).stem)
    if out_dir is None:
        out_dir = default_out_dir(doc["pipeline"]["name"], overrides, modifiers)
    if command is None:
        command = f"pipesph.api.run({str(path)!r}, {dict(overrides or {})!r})"
    return run_document(doc, out_dir, quiet, overwrite=overwrite, command=command,
                        notices=notices)


def run_document(doc: dict, out_dir=None, quiet: bool = True, state: State | None = None, *,
                 overwrite: bool = False, command=None, notices=None) -> RunResult:
    """Run an already loaded document (studies that edit parameters in Python).

    With ``state`` (from a checkpoint) the run continues in ``out_dir`` as a resume does
    (prefer :func:`resume`, which also checks the folder and the overrides).
    """
    name = doc["pipeline"].get("name", "run")
    out = Path(out_dir) if out_dir else Path("runs") / name
    comm = _world()
    pipeline = build_pipeline(doc, get_registry(), out_dir=out, quiet=quiet)  # validation first
    make_distributed(pipeline, comm, quiet)
    command = command_text(command)
    created = not out.exists()
    lock = on_root(comm, lambda: _claim_folder(out, doc, created))
    resuming = state is not None

    def prepare():
        return on_root(comm, prepare_folder)

    def prepare_folder():
        previous = None
        if resuming:
            previous = read_summary(out)
            pipeline.context.resumed_at = int(state.scalars.get("step", 0))
        else:
            found = run_files(out, pipeline)
            if found and not overwrite:
                shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
                resume = (f"continue it with `pipesph resume {out}`, "
                          if (out / RESOLVED_NAME).exists() else "")  # else not resumable
                raise PipelineError(
                    f"'{out}' holds the outputs of another run ({shown}); {resume}choose "
                    "another --out, or pass --overwrite to replace it", file=doc["leaf"],
                    key="--out")
            if overwrite:
                remove_files(out, found + [SUMMARY_NAME])
        history = [history_entry("resume" if resuming else "run",
                                  doc.get("overrides", {}), command)]
        text = tomli_w.dumps(provenance(pipeline, history))
        write_atomic(out / RESOLVED_NAME, text)
        pipeline.context.provenance_toml = text
        return previous

    try:
        return execute(pipeline, out, state, resuming=resuming, prepare=prepare, lock=lock,
                        command=command, action="resume" if resuming else "run",
                        notices=notices)
    except PipelineError as exc:
        if exc.key == "--out" and created:  # refused: leave nothing behind
            with contextlib.suppress(OSError):
                out.rmdir()
        raise


