"""What the writers of :mod:`pipesph.io.netcdf` and :mod:`pipesph.io.vtkhdf` share: a file
appended to one record (a NetCDF record, a VTKHDF step) at a time, flushed after each, and
reopened to resume a run.

* :func:`check_parent_dir`: a clear ``OSError`` naming the file when its folder cannot take
  a new one, before anything is written;
* :func:`records_kept`: how many records a resume keeps (those up to its restart time);
* :class:`AppendedFile`: ``path``, ``len()``, ``closed``, the flush after every record (with
  ``fsync`` on request), an idempotent ``close()``, the context manager and ``repr``.
"""
from __future__ import annotations

import errno
import os

import numpy as np

__all__ = ["AppendedFile", "check_parent_dir", "records_kept"]


def check_parent_dir(path: str, kind: str) -> None:
    """Raise a clear OSError naming *path* when its directory cannot take a new file; *kind*
    names the format in the message (``"NetCDF"``, ``"VTKHDF"``)."""
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.exists(parent):
        raise FileNotFoundError(
            errno.ENOENT, f"cannot create {kind} file: directory {parent!r} does not exist",
            path)
    if not os.path.isdir(parent):
        raise NotADirectoryError(
            errno.ENOTDIR, f"cannot create {kind} file: {parent!r} is not a directory", path)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(
            errno.EACCES, f"cannot create {kind} file: directory {parent!r} is not writable",
            path)


def records_kept(times, after_time: float | None) -> int:
    """How many leading records of a file with these *times* a resume keeps: all of them
    without *after_time*, else those before the first record later than it (a NaN time
    counts as later)."""
    times = np.asarray(times, dtype=np.float64)
    if after_time is None:
        return len(times)
    later = np.flatnonzero(~(times <= float(after_time)))
    return int(later[0]) if later.size else len(times)


class AppendedFile:
    """Base of the writers: the file at ``_path`` holds ``_records`` completed records.

    A subclass sets ``_path``, ``_records``, ``_closed``, ``_fsync`` and ``_fd`` (by
    :meth:`_open_fd`), and defines :meth:`_sync_file` (hand what was written to the operating
    system) and :meth:`_close_file`.
    """

    #: What a record is called in ``repr`` ("records", "steps").
    _record_name = "records"

    @property
    def path(self) -> str:
        """Path of the file being written."""
        return self._path

    def __len__(self) -> int:
        return self._records

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{type(self).__name__} for {self._path!r} is closed")

    def _open_fd(self) -> None:
        """A descriptor to ``fsync`` the file through, when asked for (``_fsync``)."""
        self._fd = os.open(self._path, os.O_RDONLY) if self._fsync else None

    def _sync_file(self) -> None:
        raise NotImplementedError

    def _close_file(self) -> None:
        raise NotImplementedError

    def _flush(self) -> None:
        """Hand the data to the operating system (enough when the process is killed); with
        ``fsync`` also to the disk (survives a power loss)."""
        self._sync_file()
        if self._fd is not None:
            os.fsync(self._fd)

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._close_file()
        finally:
            if getattr(self, "_fd", None) is not None:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{self._records} {self._record_name}"
        return f"{type(self).__name__}({self._path!r}, {state})"
