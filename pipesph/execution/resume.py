"""Resume: finish a stopped, interrupted, killed or diverged run from its last checkpoint
(bit for bit as the uninterrupted run), or from the start when there is none."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import tomli_w

from ..engine.build import Pipeline, build_pipeline
from ..engine.errors import PipelineError
from ..engine.loader import resolved_document
from ..engine.registry import get_registry
from .execute import _world, execute, make_distributed, on_root
from .folders import (
    LAST_GOOD_NAME,
    RESOLVED_NAME,
    FolderLock,
    closest_run_folder,
    output_files,
    remove_files,
    write_atomic,
)
from .summary import RunResult, command_text, history_entry, read_summary

#: Tool parameters a resume may change (by tool name): they decide when to stop, what to
#: record and when to checkpoint, never a value computed so far. A tool class may add its own
#: with a ``resume_safe`` tuple of parameter names.
RESUME_SAFE: dict[str, frozenset[str]] = {
    "loop.time": frozenset({"t_end", "steps"}),
    "output.series": frozenset({"every"}),
    "output.particles": frozenset({"every"}),
    "output.checkpoint": frozenset({"every", "every_seconds"}),
    "check.energy": frozenset({"max_change"}),
    "check.state": frozenset({"rho_min", "rho_max"}),
}


def _read_checkpoint(path: Path):
    from ..io.checkpoint import load_checkpoint

    try:
        return load_checkpoint(path)
    except (OSError, ValueError, KeyError) as exc:
        raise PipelineError(f"unreadable checkpoint: {exc}", file=str(path)) from None


def _parse_saved(text: str, where: str) -> dict:
    try:
        saved = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"unreadable saved pipeline: {exc}", file=where) from None
    if not isinstance(saved, dict) or "tools" not in saved:
        raise PipelineError("unreadable saved pipeline: no [[tools]]", file=where)
    return saved


def _build_saved(saved: dict, where: str, overrides=None, out_dir=None, quiet=True) -> Pipeline:
    from ..engine.loader import load_text

    body = {k: v for k, v in saved.items() if k != "provenance"}
    doc = load_text(tomli_w.dumps(body), where, overrides, check_unused=False)
    return build_pipeline(doc, get_registry(), out_dir=out_dir, quiet=quiet)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _changes(a: Pipeline, b: Pipeline) -> tuple[list[str], list[tuple]]:
    """(changes that alter the computation, safe changes as (tool, key, old, new))."""
    if a.context.ndim != b.context.ndim or a.context.real != b.context.real:
        return ["the dimension or precision (key 'pipeline.precision')"], []
    ta, tb = list(a.walk()), list(b.walk())
    if [(t.id, t.name) for t in ta] != [(t.id, t.name) for t in tb]:
        ids_a, ids_b = {t.id for t in ta}, {t.id for t in tb}
        diff = sorted(ids_a ^ ids_b) or ["(order)"]
        return [f"the tools that run ({', '.join(diff[:3])}; an 'enabled' flag)"], []
    unsafe, safe = [], []
    for x, y in zip(ta, tb):
        allowed = RESUME_SAFE.get(x.name, frozenset()) | set(getattr(type(x), "resume_safe", ()))
        pa, pb = x._param_values, y._param_values
        for key in sorted(pa.keys() | pb.keys()):
            old, new = pa.get(key), pb.get(key)
            if _same(old, new):
                continue
            if key in allowed:
                safe.append((x, key, old, new))
            else:
                unsafe.append(f"tool '{x.id}' key '{key}' ({old!r} -> {new!r})")
    return unsafe, safe


def _safe_parameter_names(doc: dict) -> list[str]:
    """Top-level parameters that feed only resume-safe tool keys (for messages)."""
    found: set[str] = set()
    stack = list(doc.get("tools", [])) + [e for b in doc.get("blocks", {}).values() for e in b]
    while stack:
        entry = stack.pop()
        stack.extend(entry.get("body", []))
        for key in RESUME_SAFE.get(entry.get("tool", ""), ()):
            value = entry.get(key)
            if isinstance(value, str) and value.startswith("$"):
                found.add(value[1:])
    return sorted(found)


def _check_overrides(base: Pipeline, saved: dict, where: str, overrides: dict, run_dir: Path,
                     position: tuple[int, float] | None) -> None:
    """Refuse (exit 2) an override that would change what was computed so far."""
    safe_names = ", ".join(_safe_parameter_names(base.document)) or "none"
    for name, value in overrides.items():
        single = _build_saved(saved, where, {name: value})
        unsafe, safe = _changes(base, single)
        if unsafe:
            raise PipelineError(
                f"resume cannot change {name!r}: it changes {unsafe[0]}, so the continued run "
                f"would not be the one computed so far (a resume may change: {safe_names}); "
                f"start a new run instead", file=where, key=f"--set {name}")
        if position is None:
            continue
        step, t = position
        for tool, key, _old, new in safe:
            if tool.name == "loop.time" and key == "t_end" and 0 < new < t:
                raise PipelineError(f"the run is already at t = {t:.6g} s (step {step}); t_end "
                                    f"must not be earlier, got {new!r}", file=where,
                                    key=f"--set {name}")
            if tool.name == "loop.time" and key == "steps" and 0 < new < step:
                raise PipelineError(f"the run is already at step {step}; steps must not be "
                                    f"fewer, got {new!r}", file=where, key=f"--set {name}")


def _update_netcdf_provenance(path: Path, context) -> None:
    """The resumed run's provenance in a NetCDF output it appends to: the global attributes
    ``pipeline``, ``history`` (one line more) and every ``param_<name>`` (a resume may change
    ``t_end`` and the output schedules)."""
    from ..io.netcdf import update_global_attributes
    from ..tools.output import global_attributes

    attrs = global_attributes(context, "")
    update_global_attributes(path, {k: v for k, v in attrs.items()
                                    if k in ("pipeline", "history") or k.startswith("param_")})


def resume(run_dir, overrides: dict | None = None, quiet: bool = True,
           checkpoint: str | None = None, *, command=None, notices=None) -> RunResult:
    """Finish a stopped, interrupted, killed or diverged run in ``run_dir``.

    The pipeline is the one saved in ``pipeline.resolved.toml`` (or, in folders without one,
    in the checkpoint). With a checkpoint the run continues from it: outputs are appended, the
    records after the checkpoint replaced, repeating the uninterrupted run bit for bit (same
    thread count). Without one it starts again from the beginning (the partial records are
    dropped), which is also what an uninterrupted run computes. ``overrides`` may only change
    what does not alter the computation so far (:data:`RESUME_SAFE`: ``t_end``, output and
    checkpoint schedules, divergence thresholds); anything else is a PipelineError naming the
    parameter. The resume is appended to the provenance history (pipeline.resolved.toml and
    the NetCDF attribute ``pipeline``) and to run.json.
    """
    run_dir = Path(run_dir)
    overrides = dict(overrides or {})
    resolved = run_dir / RESOLVED_NAME
    state = None
    if resolved.is_file():
        where = str(resolved)
        try:
            saved = _parse_saved(resolved.read_text(encoding="utf-8"), where)
        except (OSError, UnicodeDecodeError) as exc:
            raise PipelineError(f"cannot read the saved pipeline: {exc}", file=where) from None
    else:
        ck = run_dir / (checkpoint or "checkpoint.h5")
        if not ck.exists():
            what = "does not exist" if not run_dir.exists() else \
                f"is not a run folder (no {RESOLVED_NAME}, no checkpoint {ck.name})"
            close = closest_run_folder(run_dir)
            hint = f"; did you mean {str(close)!r}?" if close is not None else ""
            raise PipelineError(f"nothing to resume: '{run_dir}' {what}{hint}",
                                file=str(run_dir))
        state, text = _read_checkpoint(ck)
        where = str(ck)
        saved = _parse_saved(text, where)
    base = _build_saved(saved, where)
    ck_name = checkpoint or next((t.file for t in base.walk() if t.name == "output.checkpoint"),
                                 "checkpoint.h5")
    ck = run_dir / ck_name
    comm = _world()  # one rank of an MPI job: rank 0 holds the folder
    lock = on_root(comm, lambda: FolderLock(run_dir, where).acquire())
    try:
        if state is None and ck.exists():
            state, text = _read_checkpoint(ck)
            unsafe = []  # the saved pipeline decides; the checkpoint's copy must agree with it
            if text.strip():
                unsafe, _ = _changes(base, _build_saved(_parse_saved(text, str(ck)), str(ck)))
            if unsafe:
                raise PipelineError(f"the checkpoint was written by another pipeline than "
                                    f"{RESOLVED_NAME} ({unsafe[0]})", file=str(ck))
        position = None
        if state is not None:
            position = (int(state.scalars.get("step", 0)), float(state.scalars.get("t", 0.0)))
        _check_overrides(base, saved, where, overrides, run_dir, position)
        pipeline = _build_saved(saved, where, overrides, out_dir=run_dir, quiet=quiet)
        make_distributed(pipeline, comm, quiet)
        return _resume_in(pipeline, run_dir, saved, overrides, state, position, lock, command,
                          notices)
    except BaseException:
        if lock is not None:
            lock.release()
        raise


def _resume_in(pipeline: Pipeline, run_dir: Path, saved: dict, overrides: dict, state,
               position, lock: FolderLock, command, notices) -> RunResult:
    command = command_text(command if command is not None else
                            f"pipesph.api.resume({str(run_dir)!r}, {overrides!r})")
    prov = dict(saved.get("provenance", {}))
    history = list(prov.get("history", []))
    if not history:  # a folder written before the history existed
        history = [{"action": "run", "time": prov.get("created", ""), "command": "",
                    "overrides": dict(prov.get("overrides", {}))}]
    history.append(history_entry(
        "resume", overrides, command,
        from_step=position[0] if position else 0,
        from_checkpoint=position is not None))
    prov["history"] = history
    resuming = state is not None
    comm = pipeline.context.comm

    def prepare():
        return on_root(comm, prepare_folder)

    def prepare_folder():
        from ..io.checkpoint import stale_temporaries

        previous = read_summary(run_dir)
        remove_files(run_dir, [p.name for p in stale_temporaries(run_dir)] + [LAST_GOOD_NAME])
        remove_files(run_dir, [p.name for p in run_dir.glob("*.nc.*.tmp")])
        if resuming:
            pipeline.context.resumed_at = position[0]
        else:  # from the start: the partial records go
            remove_files(run_dir, [n for n in output_files(pipeline)])
        text = tomli_w.dumps({"provenance": prov, **resolved_document(pipeline.document)})
        write_atomic(run_dir / RESOLVED_NAME, text)
        pipeline.context.provenance_toml = text
        if resuming:
            for tool in pipeline.walk():
                if tool.name in ("output.series", "output.particles") and \
                        (run_dir / tool.file).is_file():
                    _update_netcdf_provenance(run_dir / tool.file, pipeline.context)
        return previous

    return execute(pipeline, run_dir, state, resuming=resuming, prepare=prepare, lock=lock,
                    command=command, action="resume", notices=notices)

