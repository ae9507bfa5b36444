"""Running a sweep on ``dask.distributed``: a LocalCluster of processes, or an existing
cluster (``--scheduler tcp://host:port``).

One point runs in one worker process at a time (numba's threads do the parallel work inside
it; a worker's Dask threads would only share the GIL), with ``workers x numba threads`` no
more than the cores. A rerun skips the points whose ``status.json`` says they finished (``ok``
or ``diverged``), reruns failed ones and continues killed ones from their checkpoint.
``sweep.nc`` is rewritten (atomically) after every finished point.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from ..engine.errors import PipelineError
from .results import POINTS, REFERENCE_DIR, build_dataset, reference_errors, write_dataset
from .spec import Sweep, read_sweep
from .summary import RUN_STATUS, run_status
from .worker import (
    EVENT_TOPIC,
    FINISHED,
    read_status,
    run_point,
    warm_up,
    worker_info,
    write_status,
)


@dataclass
class SweepOutcome:
    """What a sweep did: where, how many points were skipped, ran, and how they ended."""

    out_dir: Path
    n_points: int
    skipped: int
    ran: int
    counts: dict = field(default_factory=dict)
    wall_s: float = 0.0
    where: str = ""

    @property
    def exit_status(self) -> int:
        """0 when every point finished (``ok`` or ``diverged``); 1 when some failed."""
        return 1 if self.counts.get("failed", 0) or self.counts.get("invalid", 0) else 0


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def point_folder(out_dir: Path, point) -> Path:
    if point.is_reference:
        return out_dir / REFERENCE_DIR
    return out_dir / POINTS / point.name


def _prepare(out_dir: Path, sweep: Sweep) -> None:
    try:
        (out_dir / POINTS).mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise PipelineError(f"output folder '{out_dir}' cannot be written: {exc.strerror}",
                            file=sweep.display, key="--out") from None


@contextlib.contextmanager
def _sweep_lock(out_dir: Path, sweep: Sweep):
    import fcntl

    with open(out_dir / ".sweep.lock", "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise PipelineError(f"another pipesph sweep is running into '{out_dir}'",
                                file=sweep.display, key="--out") from None
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _records(sweep: Sweep, out_dir: Path) -> tuple[dict, dict | None]:
    records = {p.name: read_status(point_folder(out_dir, p)) for p in sweep.points}
    ref = read_status(point_folder(out_dir, sweep.reference)) if sweep.reference else None
    return records, ref


def check_folder(sweep: Sweep, out_dir: Path) -> None:
    """A folder holding finished points of a different sweep (other fixed settings, other
    files) is refused rather than mixed."""
    everything = list(sweep.points) + ([sweep.reference] if sweep.reference else [])
    for p in everything:
        rec = read_status(point_folder(out_dir, p))
        if rec and rec.get("status") in FINISHED and rec.get("spec") != p.spec:
            old, new = rec.get("spec", {}), p.spec
            diff = [k for k in ("pipeline", "modifiers") if old.get(k) != new.get(k)]
            o, n = old.get("overrides", {}), new.get("overrides", {})
            diff += [f"{k} = {o.get(k)!r} there, {n.get(k)!r} now"
                     for k in sorted(set(o) | set(n)) if o.get(k) != n.get(k)]
            raise PipelineError(f"'{out_dir}' holds point '{p.name}' run with other settings "
                                f"({'; '.join(diff)}): use another --out, or delete "
                                f"{point_folder(out_dir, p)}", file=sweep.display, key="--out")


def write_results(sweep: Sweep, out_dir: Path, cache: dict | None = None) -> Path:
    records, ref = _records(sweep, out_dir)
    errors = reference_errors(sweep, out_dir, records, ref, cache if cache is not None else {})
    return write_dataset(build_dataset(sweep, records, errors), out_dir)


def _copy_sweep_file(sweep: Sweep, out_dir: Path) -> None:
    target = out_dir / "sweep.toml"
    try:
        if target.exists() and target.read_text() == sweep.text:
            return
    except OSError:
        pass
    tmp = out_dir / f".sweep.toml.{os.getpid()}.tmp"
    tmp.write_text(sweep.text)
    os.replace(tmp, target)


def run_sweep(path, out=None, *, scheduler: str | None = None, workers: int | None = None,
              threads: int | None = None, overrides: dict | None = None, quiet: bool = True,
              warm: bool | None = None, sweep: Sweep | None = None) -> SweepOutcome:
    """Check and run the sweep file ``path`` into ``out`` (default ``runs/sweeps/<name>``);
    see the module docstring. Raises PipelineError for bad input before anything runs."""
    start = time.perf_counter()
    sweep = sweep or read_sweep(path, overrides)
    out_dir = Path(out) if out else sweep.default_out()
    say = (lambda *a, **k: None) if quiet else (lambda *a, **k: print(*a, **k, flush=True))
    for line in sweep.warnings:
        print(f"pipesph: warning: {line}", file=sys.stderr)
    _prepare(out_dir, sweep)
    with _sweep_lock(out_dir, sweep):
        check_folder(sweep, out_dir)
        _copy_sweep_file(sweep, out_dir)
        cache: dict = {}
        records, ref = _records(sweep, out_dir)
        everything = ([sweep.reference] if sweep.reference else []) + list(sweep.points)
        done = {p.name for p in sweep.points
                if records[p.name] and records[p.name].get("status") in FINISHED}
        pending = [p for p in sweep.points if p.name not in done]
        if sweep.reference and not (ref and ref.get("status") in FINISHED):
            pending.insert(0, sweep.reference)
        shape = " x ".join(f"{d.name} {d.size}" for d in sweep.dims) or "1"
        say(f"{sweep.display}: {len(sweep.points)} points ({shape}) into {out_dir}")
        if done:
            say(f"{len(done)} of {len(sweep.points)} points already finished: skipped")
        write_results(sweep, out_dir, cache)
        outcome = SweepOutcome(out_dir, len(sweep.points), len(done), len(pending))
        if pending:
            outcome.where = _execute(sweep, out_dir, pending, len(everything), scheduler,
                                     workers, threads, quiet, warm, cache, say)
        write_results(sweep, out_dir, cache)
        records, ref = _records(sweep, out_dir)
    for status in ("ok", "diverged", "failed", "invalid"):
        outcome.counts[status] = sum(1 for r in records.values() if r and
                                     r.get("status") == status)
    outcome.wall_s = time.perf_counter() - start
    c = outcome.counts
    say(f"{outcome.n_points} points: {c['ok']} ok, {c['diverged']} diverged, "
        f"{c['failed'] + c['invalid']} failed ({outcome.skipped} skipped, {outcome.ran} run, "
        f"{outcome.wall_s:.1f} s); results in {out_dir / 'sweep.nc'}")
    if sweep.reference and not (ref and ref.get("status") == "ok"):
        print(f"pipesph: warning: the reference run did not finish "
              f"({(ref or {}).get('status', 'pending')}: {(ref or {}).get('message', '')}); "
              f"u_error is NaN", file=sys.stderr)
    if not quiet:
        for p in sweep.points:
            r = records.get(p.name)
            if r and r.get("status") in ("failed", "invalid"):
                print(f"pipesph: point {p.name} {r['status']}: {r.get('message', '')}",
                      file=sys.stderr)
    return outcome


# --- Dask ------------------------------------------------------------------------------------

@contextlib.contextmanager
def _quiet_dask():
    """Dask's own logging down to errors while the sweep runs (its warnings about closing
    comms at shutdown are noise here)."""
    loggers = [logging.getLogger(n) for n in ("distributed", "tornado", "asyncio")]
    old = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, old):
            lg.setLevel(level)


def _client(stack: contextlib.ExitStack, sweep: Sweep, scheduler, n_workers: int):
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return stack.enter_context(Client(scheduler, timeout="20s"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise PipelineError(f"cannot connect to the Dask scheduler: {exc}",
                                file=sweep.display, key="--scheduler") from None
    cluster = stack.enter_context(LocalCluster(
        n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
        silence_logs=logging.ERROR, memory_limit=0))
    return stack.enter_context(Client(cluster))


def _plan_local(sweep: Sweep, n_runs: int, n_pending: int, workers, threads):
    n_cores = cores()
    workers = workers or sweep.workers
    threads = threads or sweep.threads
    if workers is None:
        workers = max(1, n_cores // threads) if threads else min(n_cores, n_runs)
    if threads is None:
        threads = max(1, n_cores // workers)
    if workers * threads > n_cores:
        print(f"pipesph: warning: {workers} workers x {threads} numba threads is more than the "
              f"{n_cores} cores", file=sys.stderr)
    return min(workers, n_pending), threads


def _plan_remote(client, threads) -> tuple[dict, str]:
    info = client.run(worker_info)
    nthreads = client.nthreads()
    if not info:
        return {"*": threads or 1}, "no workers yet"
    per_host: dict[str, int] = {}
    for w in info.values():
        per_host[w["host"]] = per_host.get(w["host"], 0) + 1
    plan = {addr: threads or max(1, w["cpus"] // per_host[w["host"]])
            for addr, w in info.items()}
    plan["*"] = min(plan.values())
    if any(n > 1 for n in nthreads.values()):
        print("pipesph: warning: some Dask workers have several threads; each runs one point "
              "at a time (start them with --nthreads 1, one process per point)", file=sys.stderr)
    return plan, f"{len(info)} workers on {len(per_host)} hosts"


def _execute(sweep, out_dir, pending, n_runs, scheduler, workers, threads, quiet, warm,
             cache, say) -> str:
    from distributed import as_completed
    from tqdm import tqdm

    warm = sweep.warm_up if warm is None else warm
    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_dask())
        if scheduler:
            client = _client(stack, sweep, scheduler, 0)
            threads_arg, where = _plan_remote(client, threads or sweep.threads)
            where = f"scheduler {scheduler} ({where})"
        else:
            n_workers, threads_arg = _plan_local(sweep, n_runs, len(pending), workers, threads)
            client = _client(stack, sweep, None, n_workers)
            where = f"a LocalCluster of {n_workers} processes x {threads_arg} numba threads"
        say(f"running {len(pending)} points on {where}")
        if warm:
            _warm_up(client, pending, threads_arg)
        running: set[str] = set()
        lock = threading.Lock()
        finished = n_runs - len(pending)
        bar = tqdm(total=n_runs, initial=finished, unit="pt", desc="points", disable=quiet,
                   dynamic_ncols=True, smoothing=0, file=sys.stderr)
        stack.callback(bar.close)
        counts = {"failed": 0, "diverged": 0}

        def show():
            bar.set_postfix_str(f"running {len(running)}, failed {counts['failed']}, "
                                f"diverged {counts['diverged']}", refresh=True)

        def on_event(event):
            msg = event[1] if isinstance(event, tuple) else event
            with lock:
                if msg.get("event") == "start":
                    running.add(msg.get("point"))
                else:
                    running.discard(msg.get("point"))
                show()

        with contextlib.suppress(Exception):
            client.subscribe_topic(EVENT_TOPIC, on_event)
        futures = {}
        for p in pending:
            folder = point_folder(out_dir, p)
            fut = client.submit(run_point, p.name, p.spec, str(folder.resolve()), threads_arg,
                                list(sweep.sample_t), pure=False,
                                key=f"pipesph-point-{p.name}-{uuid.uuid4().hex[:8]}",
                                priority=1 if p is sweep.reference else 0)
            futures[fut] = (p, folder)
        show()
        try:
            for fut in as_completed(list(futures)):
                p, folder = futures[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker died, the task was lost
                    rec = read_status(folder) or {}
                    rec.update(name=p.name, spec=p.spec, status="failed",
                               message=f"{type(exc).__name__}: {' '.join(str(exc).split())}")
                    rec.setdefault("summary", {})[RUN_STATUS[0]] = run_status(folder)
                    with contextlib.suppress(OSError):
                        write_status(folder, rec)
                with lock:
                    running.discard(p.name)
                    if rec.get("status") in ("failed", "invalid"):
                        counts["failed"] += 1
                    elif rec.get("status") == "diverged":
                        counts["diverged"] += 1
                    bar.update(1)
                    show()
                write_results(sweep, out_dir, cache)
        except KeyboardInterrupt:
            bar.close()
            print("pipesph: sweep interrupted; finished points are kept: rerun the same "
                  "command to continue", file=sys.stderr)
            raise
        finally:
            with contextlib.suppress(Exception):
                client.unsubscribe_topic(EVENT_TOPIC)
    return where


def _warm_up(client, pending, threads_arg) -> None:
    """One short step of each distinct kind of run on every worker, so that loading numba's
    compiled kernels is not counted in the first points' wall times."""
    groups, seen = [], set()
    for p in pending:
        key = (p.spec["pipeline"], tuple(p.spec["modifiers"]),
               tuple(sorted((k, v) for k, v in p.spec["overrides"].items()
                            if isinstance(v, (str, bool)))))
        if key not in seen:
            seen.add(key)
            groups.append((p.spec["pipeline"], p.spec["modifiers"], p.spec["overrides"]))
    addresses = list(client.scheduler_info()["workers"])
    futures = [client.submit(warm_up, groups, threads_arg, workers=[a], allow_other_workers=False,
                             pure=False, key=f"pipesph-warm-up-{uuid.uuid4().hex[:8]}")
               for a in addresses]
    client.gather(futures)
