"""Python entry points: load, check, run and resume a pipeline file (what the CLI calls).

The work is done in :mod:`pipesph.execution`, one job per module: ``folders`` (run folder
names, the files of a run, the per-folder lock), ``summary`` (``run.json``, provenance, the
result of a run), ``execute`` (load, prepare the folder, run, record the outcome) and
``resume``. This module keeps the names users and plugins import.

Run folders
-----------
A run writes into one folder (``out_dir``, default :func:`default_out_dir`): its outputs,
``pipeline.resolved.toml`` (the resolved pipeline plus a ``[provenance]`` table with the
history of the run and each resume: overrides, times, versions) and ``run.json`` (the run
summary, see :func:`read_summary`). A run whose pipeline fails validation creates nothing; a
run never replaces another run's outputs unless ``overwrite=True``; one process at a time per
folder (``.pipesph.lock``).

Resume
------
:func:`resume` finishes any run that has a ``pipeline.resolved.toml``: from its last checkpoint,
bit for bit as the uninterrupted run, or from the start when there is none. It accepts only
overrides that do not change what was computed so far (:data:`RESUME_SAFE`).
"""
from __future__ import annotations

from .execution.execute import RunInterrupted, execute, load, run, run_document
from .execution.folders import (
    LAST_GOOD_NAME,
    LOCK_NAME,
    RESOLVED_NAME,
    SUMMARY_NAME,
    FolderLock,
    closest_run_folder,
    default_out_dir,
    is_run_folder,
    prepare_out_dir,
    run_files,
)
from .execution.resume import RESUME_SAFE, resume
from .execution.summary import (
    STATUS_EXIT,
    SUMMARY_FORMAT,
    RunResult,
    provenance,
    read_summary,
)

__all__ = ["load", "run", "run_document", "resume", "execute", "read_summary", "provenance",
           "default_out_dir", "prepare_out_dir", "run_files", "is_run_folder",
           "closest_run_folder", "FolderLock", "RunResult", "RunInterrupted", "RESUME_SAFE",
           "STATUS_EXIT", "SUMMARY_FORMAT", "RESOLVED_NAME", "SUMMARY_NAME", "LOCK_NAME",
           "LAST_GOOD_NAME"]
