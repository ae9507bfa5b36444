"""Run folders: their default names, the files that belong to a run, atomic writes and the
per-folder lock.

Rules: a run whose pipeline fails validation creates nothing; a run never replaces another
run's outputs (a folder holding any is refused unless ``overwrite``, which first deletes them);
one process at a time per folder (``.pipesph.lock``, locked with ``flock``; a lock left by a
dead process is taken over).
"""
from __future__ import annotations

import argparse
import contextlib
import difflib
import hashlib
import os
import re
import socket
import threading
import time
from pathlib import Path

from ..engine.errors import PipelineError

RESOLVED_NAME = "pipeline.resolved.toml"
SUMMARY_NAME = "run.json"
LOCK_NAME = ".pipesph.lock"


def folder_argument(text: str) -> str:
    """An ``--out`` folder on the command line: any path but the empty one (which would
    silently mean the default folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty path")
    return text
LAST_GOOD_NAME = "last_good_state.h5"


def now() -> str:
    """Local time with its UTC offset, as run.json and the provenance write it."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


_UNSAFE = re.compile(r"[^A-Za-z0-9._+=,-]")


def _label_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ",".join(_label_value(v) for v in value) + "]"
    return str(value)


def default_out_dir(name: str, overrides: dict | None = None, modifiers=()) -> Path:
    """``runs/<name>`` plus ``+<modifier>`` per ``--with`` and ``,NAME=VALUE`` per override
    (sorted by name): ``runs/heun,nx=60``. Characters other than letters, digits and
    ``._+=,-`` become ``_``; a name changed that way, or longer than 80 characters, ends with
    a short hash of the full text, so two different runs never share a folder."""
    label = str(name)
    for mod in modifiers:
        label += "+" + Path(str(mod).split(":")[-1]).stem
    for key in sorted(overrides or {}):
        label += f",{key}={_label_value(overrides[key])}"
    safe = _UNSAFE.sub("_", label)
    if safe != label or len(safe) > 80:
        digest = hashlib.sha1(label.encode()).hexdigest()[:8]
        safe = f"{safe[:64]}-{digest}"
    if safe.startswith(".") or safe.startswith("-"):
        safe = "_" + safe[1:]
    return Path("runs") / safe


def prepare_out_dir(out_dir, pipeline_name: str, source: str) -> Path:
    """Create ``out_dir`` (default ``runs/<name>``) and check it can be written."""
    path = Path(out_dir) if out_dir else Path("runs") / pipeline_name
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise PipelineError(f"output directory '{path}' cannot be written: {exc.strerror}",
                            file=source, key="--out") from None
    return path


def output_files(pipeline) -> list[str]:
    """File names the pipeline's writers and checkpoints write into the run folder."""
    names = []
    for tool in pipeline.walk():
        if tool.name.startswith("output.") and isinstance(getattr(tool, "file", None), str):
            names.append(tool.file)
    return names


def run_files(folder, pipeline=None) -> list[str]:
    """Names of the files in ``folder`` that belong to a run (what a new run would replace):
    ``pipeline.resolved.toml``, ``last_good_state.h5``, the files ``pipeline`` writes and, in
    a run folder (one with ``pipeline.resolved.toml`` or ``run.json``), every NetCDF and HDF5
    file and temporary file of a killed write."""
    folder = Path(folder)
    own = {RESOLVED_NAME, LAST_GOOD_NAME, *(output_files(pipeline) if pipeline else ())}
    try:
        names = sorted(p.name for p in folder.iterdir())
    except OSError:
        return []
    marked = RESOLVED_NAME in names or SUMMARY_NAME in names
    return [n for n in names if n in own or (marked and (
        n.endswith((".nc", ".h5")) or re.search(r"\.(nc|h5)\.\d+\.tmp$", n)))]


def remove_files(folder: Path, names) -> None:
    for name in names:
        with contextlib.suppress(FileNotFoundError):
            (folder / name).unlink()


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


class FolderLock:
    """``.pipesph.lock`` in a run folder, locked with ``flock`` while a process works there.

    The kernel drops the lock when its process dies, so a lock file left by a killed run is
    taken over; a lock held by a live process is refused (exit status 2), naming its pid.
    """

    def __init__(self, folder: Path, source: str | None = None):
        self.folder, self.path, self.source = Path(folder), Path(folder) / LOCK_NAME, source
        self.fd: int | None = None

    def acquire(self) -> FolderLock:
        import fcntl

        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise PipelineError(f"output directory '{self.folder}' cannot be written: "
                                    f"{exc.strerror}", file=self.source, key="--out") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_lock(fd)
                os.close(fd)
                raise PipelineError(
                    f"another pipesph process{holder} is running in '{self.folder}' (lock file "
                    f"{LOCK_NAME}); wait for it to end or choose another folder",
                    file=self.source, key="--out") from None
            except OSError:  # no flock on this file system: trust a live pid only
                holder = _read_lock(fd)
                pid = _lock_pid(fd)
                if pid and pid != os.getpid() and _alive(pid):
                    os.close(fd)
                    raise PipelineError(f"another pipesph process{holder} is running in "
                                        f"'{self.folder}' (lock file {LOCK_NAME})",
                                        file=self.source, key="--out") from None
            try:  # the previous holder may have removed the file while we waited
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()} {socket.gethostname()} {now()}\n".encode())
                return self
            os.close(fd)
        raise PipelineError(f"cannot lock '{self.path}'", file=self.source, key="--out")

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        with contextlib.suppress(OSError):
            os.close(self.fd)
        self.fd = None


def _read_lock(fd: int) -> str:
    pid = _lock_pid(fd)
    return f" (pid {pid})" if pid else ""


def _lock_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 200, 0).decode(errors="replace").split()
        return int(text[0]) if text else None
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_run_folder(folder) -> bool:
    """Whether ``folder`` holds a run (its ``pipeline.resolved.toml`` or ``run.json``)."""
    folder = Path(folder)
    return (folder / RESOLVED_NAME).is_file() or (folder / SUMMARY_NAME).is_file()


def closest_run_folder(folder) -> Path | None:
    """The run folder whose path is closest to ``folder`` (for "did you mean"): among the
    run folders beside it, below it and under ``runs/``; None when there is none."""
    folder = Path(folder)
    places = {folder.parent, folder, Path("runs")}
    candidates: list[Path] = []
    for place in places:
        with contextlib.suppress(OSError):
            candidates += [p for p in place.iterdir() if p.is_dir() and is_run_folder(p)]
    if not candidates:
        return None
    names = {str(p): p for p in candidates}
    close = difflib.get_close_matches(str(folder), list(names), n=1, cutoff=0.0)
    return names[close[0]] if close else None
