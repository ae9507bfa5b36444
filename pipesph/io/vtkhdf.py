"""Particle snapshots as one VTKHDF file with time steps, for ParaView (h5py).

The file is a temporal ``PolyData`` in the VTKHDF format, version 2.0 (read natively by
VTK >= 9.3 and ParaView >= 5.12, "VTKHDF Reader"): one vertex cell per particle, the
positions as ``Points`` (z = 0 in 2-D), every other field as a point-data array (vectors as
3-component arrays, zero-padded in 2-D), all time steps in the one file.

Layout (``n`` particles, ``cap`` steps of room)::

    /VTKHDF  attributes Version = [2, 0], Type = "PolyData"
        NumberOfPoints [n]                    one part, shared by every step
        Points (cap n, 3)                     step s in rows s n .. (s + 1) n
        Vertices/{NumberOfCells [n], NumberOfConnectivityIds [n], Offsets 0..n,
                  Connectivity 0..n-1}        the topology, written once
        Lines, Polygons, Strips               empty
        PointData/<name> (cap n[, 3])         step s in rows s n .. (s + 1) n
        PointData/<static name> (n)           written once (the particle id)
        Steps -> /pipesph/steps_a or /pipesph/steps_b   (a soft link)
    /pipesph/steps_a, /pipesph/steps_b        two copies of the Steps group:
        attribute NSteps, Values (NSteps,)    the times
        PointOffsets, PointDataOffsets/<name>, PartOffsets, NumberOfParts, CellOffsets,
        ConnectivityIdOffsets (cap[, 4])      filled for all cap steps (shared, hard links)
    /  attributes: the run's provenance (title, history, source, the pipeline, param_*)

Crash tolerance
---------------
A run killed at any moment must leave a file that VTK reads, holding every completed step.
HDF5 updates several objects at times of its own choosing (see :mod:`pipesph.io.netcdf`),
and VTK's reader needs ``Steps/NSteps`` to equal the length of ``Steps/Values`` (with a
longer ``Values`` it corrupts its memory: seen with VTK 9.7; with a shorter one it shows a
step with a garbage time): two objects that no single write of HDF5 updates together. So
the file keeps two copies of the Steps group and the visible one is chosen by the soft link
``/VTKHDF/Steps``. Appending a step

1. writes the step's rows of ``Points`` and ``PointData``, inside space allocated when the
   file was made (every offset array already holds the offsets of all ``cap`` steps), and
   flushes: nothing visible changed;
2. sets ``NSteps`` and ``Values`` of the hidden copy (inside its preallocated chunk) and
   flushes: nothing visible changed;
3. points the soft link at that copy and flushes: the commit. In an old-style HDF5 group the
   two targets differ by one character, so the commit changes one byte of the file
   (checked by the tests), which no kill can leave half written.

Making the file and growing it (when ``cap`` steps are used up, the room doubles) write a
new file next to it and rename it over the old one, so neither is ever seen half done.
Experiment (what ``tests/test_outputs.py::test_vtkhdf_sigkill_then_resume_then_sigkill``
does once, repeated while developing): a child appending steps of 20,000 particles (room
for 2 steps at first, so it also grows the file), killed at a random moment after 1-12
steps, then reopened by a second child that appends more and is killed too; after each
kill the file read back with VTK 9.7's reader in a separate process, every step value by
value. 140 kills: every file held every reported step with its exact values, none was
unreadable. (The first layout tried, one Steps group committed by ``NSteps`` then
``Values``, left a step with a garbage time in one kill of twelve.) VTK 9.3.1 reads the
files too. A file of one step reads as a dataset without time (VTK's choice).

Like the NetCDF writers, ``flush`` hands the data to the operating system (enough when the
process is killed); ``fsync=True`` also survives a power loss.
"""
from __future__ import annotations

import errno
import os
from collections.abc import Mapping

import h5py
import numpy as np

from .appending import AppendedFile, check_parent_dir, records_kept

__all__ = ["VERSION", "VtkHdfWriter", "read_steps"]

#: VTKHDF format version written (2.0: temporal data and PolyData, VTK >= 9.3).
VERSION = (2, 0)
_TOPOLOGIES = ("Vertices", "Lines", "Polygons", "Strips")
#: The two copies of the Steps group (names of equal length: see the module docstring).
_STEPS = ("/pipesph/steps_a", "/pipesph/steps_b")
_FLOATS = {"float64": np.dtype("float64"), "float32": np.dtype("float32")}


def _attr(value):
    """A root attribute as h5py stores it (booleans as the int32 0/1, like the NetCDF files)."""
    if isinstance(value, (bool, np.bool_)):
        return np.int32(int(value))
    return value


class VtkHdfWriter(AppendedFile):
    """Append particle snapshots to a temporal VTKHDF PolyData file.

    Parameters
    ----------
    path:
        File to write: made (or replaced, if it exists) at the first :meth:`append`, as a
        temporary file renamed over it.
    n_points:
        Number of particles (>= 1), the same in every step.
    arrays:
        ``name -> {"components": 1 or 3, "dtype": "float64"|"float32"|"int64"|"int32",
        "static": bool}`` for the point-data arrays; a static array is written once
        (``static_values``) and shown at every step.
    attrs:
        Attributes of the file's root group (provenance: title, history, the pipeline).
    dtype:
        Storage of the positions (``"float64"`` or ``"float32"``).
    static_values:
        ``name -> (n_points,)`` array for each static array.
    capacity:
        Steps of room made at first (doubled whenever used up).
    fsync:
        Also ``fsync`` after every step.
    """

    _record_name = "steps"

    def __init__(self, path, n_points: int, arrays: Mapping[str, Mapping], attrs=None,
                 dtype="float64", *, static_values: Mapping | None = None, capacity: int = 8,
                 fsync: bool = False):
        self._closed = True
        self._path = os.fspath(path)
        if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) \
                or n_points < 1:
            raise ValueError(f"n_points must be an integer >= 1, got {n_points!r}")
        if np.dtype(dtype).name not in _FLOATS:
            raise ValueError(f"dtype must be 'float64' or 'float32', got {dtype!r}")
        self._n = int(n_points)
        self._real = np.dtype(dtype)
        self._arrays = {}
        for name, spec in arrays.items():
            if not isinstance(name, str) or not name or "/" in name:
                raise ValueError(f"array names must be non-empty strings without '/': {name!r}")
            comps = int(spec.get("components", 1))
            if comps not in (1, 3):
                raise ValueError(f"array {name!r}: components must be 1 or 3, got {comps}")
            adt = np.dtype(spec.get("dtype", self._real))
            if adt.kind not in "fi":
                raise ValueError(f"array {name!r}: dtype must be a float or an integer")
            self._arrays[name] = {"components": comps, "dtype": adt,
                                  "static": bool(spec.get("static", False))}
        static_values = dict(static_values or {})
        static = {}
        for name, spec in self._arrays.items():
            if spec["static"]:
                if name not in static_values:
                    raise ValueError(f"array {name!r} is static: give its values")
                static[name] = self._row(name, static_values.pop(name))
        if static_values:
            raise KeyError(f"static values for {sorted(static_values)}, not static arrays")
        self._attrs = dict(attrs or {})
        self._static = static
        self._fsync = fsync
        check_parent_dir(self._path, "VTKHDF")
        # at least 2: an array is static exactly when it is n rows long with zero offsets
        self._cap = max(2, int(capacity))
        self._records = 0
        self._times: list[float] = []
        self._pending_first = True     # the file is made with its first step (see append)
        self._f = None
        self._fd = None
        self._active = 0
        self._closed = False

    # -- reopening ---------------------------------------------------------------------

    @classmethod
    def open_existing(cls, path, after_time: float | None = None, *,
                      fsync: bool = False) -> VtkHdfWriter:
        """Reopen a file this class wrote, to append more steps (resuming a run).

        With *after_time*, the steps with a time later than it are dropped at once. A file
        left between the two last writes of an append (see the module docstring) is
        repaired: the step without its time is dropped.
        """
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(errno.ENOENT, "no VTKHDF file to resume", path)
        if os.path.exists(path + ".tmp"):     # a file being made or grown when killed
            os.unlink(path + ".tmp")
        self = cls.__new__(cls)
        self._path, self._fsync, self._closed = path, fsync, True
        f = h5py.File(path, "r+")
        try:
            root = f["VTKHDF"]
            link = root.get("Steps", getlink=True)
            if root.attrs.get("Type") != b"PolyData" or not isinstance(link, h5py.SoftLink) \
                    or link.path not in _STEPS:
                raise ValueError(f"{path!r} is not a VTKHDF file written by {cls.__name__}")
            steps = f[link.path]
            times = np.asarray(steps["Values"][:], dtype=np.float64)
            keep = records_kept(times, after_time)
            self._n = int(root["NumberOfPoints"][0])
            self._real = root["Points"].dtype
            self._cap = int(root["Points"].shape[0] // self._n)
            self._arrays = {}
            for name, ds in root["PointData"].items():
                static = ds.shape[0] == self._n and not np.any(
                    steps["PointDataOffsets"][name][:])
                self._arrays[name] = {"components": 1 if ds.ndim == 1 else ds.shape[1],
                                      "dtype": ds.dtype, "static": bool(static)}
            self._attrs = {k: v for k, v in f.attrs.items()}
            self._static = {name: root["PointData"][name][:]
                            for name, spec in self._arrays.items() if spec["static"]}
        except BaseException:
            f.close()
            raise
        self._f, self._fd = f, None
        self._active = _STEPS.index(link.path)
        self._times = [float(t) for t in times]
        self._records = len(times)
        self._closed = False
        if keep == 0:           # nothing left: the next append makes the file anew
            self.close()
            os.unlink(path)
            self._closed, self._f = False, None
            self._records, self._times, self._pending_first = 0, [], True
            return self
        self._pending_first = False
        self._open_fd()
        if keep < self._records:
            self._publish(self._times[:keep])
        return self

    # -- properties -----------------------------------------------------------------------

    @property
    def n_steps(self) -> int:
        """Completed steps in the file."""
        return self._records

    @property
    def capacity(self) -> int:
        return self._cap

    # -- writing --------------------------------------------------------------------------

    def _row(self, name: str, value) -> np.ndarray:
        spec = self._arrays[name]
        arr = np.asarray(value)
        if spec["components"] == 3 and arr.ndim == 2 and arr.shape[0] == self._n \
                and arr.shape[1] in (1, 2, 3):
            padded = np.zeros((self._n, 3), spec["dtype"])
            padded[:, :arr.shape[1]] = arr
            return padded
        shape = (self._n,) if spec["components"] == 1 else (self._n, 3)
        if arr.shape != shape:
            raise ValueError(f"array {name!r}: expected shape {shape} (or (n, 2) for a "
                             f"vector), got {arr.shape}")
        return np.ascontiguousarray(arr, dtype=spec["dtype"])

    def _points(self, points) -> np.ndarray:
        arr = np.asarray(points, dtype=self._real)
        if arr.ndim != 2 or arr.shape[0] != self._n or arr.shape[1] not in (1, 2, 3):
            raise ValueError(f"points: expected shape ({self._n}, 2 or 3), got {arr.shape}")
        out = np.zeros((self._n, 3), self._real)
        out[:, :arr.shape[1]] = arr
        return out

    def append(self, time: float, points, values: Mapping[str, np.ndarray]) -> None:
        """Write the step at *time*: *points* ``(n, 2|3)`` and every non-static array."""
        self._check_open()
        unknown = [k for k in values if k not in self._arrays or self._arrays[k]["static"]]
        if unknown:
            raise KeyError(f"unknown or static array(s) {unknown} for {self._path!r}")
        missing = [k for k, spec in self._arrays.items()
                   if not spec["static"] and k not in values]
        if missing:
            raise KeyError(f"missing array(s) {missing} for {self._path!r}")
        rows = {k: self._row(k, v) for k, v in values.items()}
        pts = self._points(points)
        t = float(time)
        if self._pending_first:
            self._make(self._cap, [(t, pts, rows)])
            return
        if self._records >= self._cap:
            self._make(max(2 * self._cap, self._records + 1), None)
        self._write_step(self._f, self._records, pts, rows)
        self._flush()
        self._publish(self._times + [t])

    def _write_step(self, f, s: int, pts, rows) -> None:
        root = f["VTKHDF"]
        lo, hi = s * self._n, (s + 1) * self._n
        root["Points"][lo:hi] = pts
        for name, row in rows.items():
            root["PointData"][name][lo:hi] = row

    def _publish(self, times: list[float]) -> None:
        """Make *times* the file's steps: fill the hidden Steps copy, then switch the link."""
        hidden = 1 - self._active
        steps = self._f[_STEPS[hidden]]
        h5py.h5a.open(steps.id, b"NSteps").write(np.array(len(times), np.int64))
        values = steps["Values"]
        values.resize((len(times),))
        values[:] = np.asarray(times, np.float64)
        self._flush()
        root = self._f["VTKHDF"]
        del root["Steps"]
        root["Steps"] = h5py.SoftLink(_STEPS[hidden])
        self._flush()
        self._active = hidden
        self._times = list(times)
        self._records = len(times)

    def _sync_file(self) -> None:
        self._f.flush()

    # -- making and growing the file ---------------------------------------------------

    def _make(self, cap: int, first_steps) -> None:
        """Write a complete file with room for *cap* steps, holding *first_steps* (a list of
        ``(time, points, rows)``) or the current file's steps, next to the target, and
        rename it over the target."""
        tmp = self._path + ".tmp"
        n, real = self._n, self._real
        with h5py.File(tmp, "w") as f:
            for key, val in self._attrs.items():
                f.attrs[key] = _attr(val)
            root = f.create_group("VTKHDF")
            root.attrs["Version"] = np.array(VERSION, np.int64)
            root.attrs.create("Type", np.bytes_("PolyData"), dtype=h5py.string_dtype("ascii", 8))
            root.create_dataset("NumberOfPoints", data=np.array([n], np.int64))
            root.create_dataset("Points", shape=(cap * n, 3), dtype=real)
            for top in _TOPOLOGIES:
                g = root.create_group(top)
                m = n if top == "Vertices" else 0
                g.create_dataset("NumberOfCells", data=np.array([m], np.int64))
                g.create_dataset("NumberOfConnectivityIds", data=np.array([m], np.int64))
                g.create_dataset("Offsets", data=np.arange(m + 1, dtype=np.int64))
                g.create_dataset("Connectivity", data=np.arange(m, dtype=np.int64))
            pdata = root.create_group("PointData")
            steps = f.create_group(_STEPS[0])
            offsets = steps.create_group("PointDataOffsets")
            step_rows = np.arange(cap, dtype=np.int64) * n
            for name, spec in self._arrays.items():
                shape = (n,) if spec["components"] == 1 else (n, 3)
                if spec["static"]:
                    pdata.create_dataset(name, data=self._static[name])
                    offsets.create_dataset(name, data=np.zeros(cap, np.int64))
                else:
                    pdata.create_dataset(name, shape=(cap * shape[0],) + shape[1:],
                                         dtype=spec["dtype"])
                    offsets.create_dataset(name, data=step_rows)
            steps.create_dataset("PointOffsets", data=step_rows)
            steps.create_dataset("PartOffsets", data=np.zeros(cap, np.int64))
            steps.create_dataset("NumberOfParts", data=np.ones(cap, np.int64))
            steps.create_dataset("CellOffsets", data=np.zeros((cap, 4), np.int64))
            steps.create_dataset("ConnectivityIdOffsets", data=np.zeros((cap, 4), np.int64))
            if first_steps is None:          # growing: copy the committed steps
                old = self._f["VTKHDF"]
                k = self._records * n
                root["Points"][:k] = old["Points"][:k]
                for name, spec in self._arrays.items():
                    if not spec["static"]:
                        pdata[name][:k] = old["PointData"][name][:k]
                times = list(self._times)
            else:
                for s, (_t, pts, rows) in enumerate(first_steps):
                    self._write_step(f, s, pts, rows)
                times = [t for t, _, _ in first_steps]
            # (a contiguous dataset gets all its space at its first write, i.e. now)
            other = f.create_group(_STEPS[1])
            for name in ("PointDataOffsets", "PointOffsets", "PartOffsets", "NumberOfParts",
                         "CellOffsets", "ConnectivityIdOffsets"):
                other[name] = steps[name]           # hard links: one copy of the offsets
            for g in (steps, other):
                g.attrs["NSteps"] = np.int64(len(times))
                # one chunk with room for every step, allocated now (times is not empty)
                g.create_dataset("Values", data=np.array(times, np.float64), maxshape=(None,),
                                 chunks=(cap,))
            root["Steps"] = h5py.SoftLink(_STEPS[0])
        if self._fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        if self._f is not None:
            self._f.close()
            if self._fd is not None:
                os.close(self._fd)
        os.replace(tmp, self._path)
        self._f = h5py.File(self._path, "r+")
        self._open_fd()
        self._cap = cap
        self._active = 0
        self._times = times
        self._records = len(times)
        self._pending_first = False

    # -- closing --------------------------------------------------------------------------

    def _close_file(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            f.close()


def read_steps(path) -> tuple[np.ndarray, dict]:
    """The times and, per step, the points and arrays of a file :class:`VtkHdfWriter` wrote,
    read with h5py (no VTK needed): ``(times, {"points": [..], name: [..]})``."""
    with h5py.File(path, "r") as f:
        root = f["VTKHDF"]
        steps = root["Steps"]
        nsteps = int(steps.attrs["NSteps"])
        times = steps["Values"][:nsteps]
        n = int(root["NumberOfPoints"][0])
        out = {"points": []}
        for s in range(nsteps):
            lo = int(steps["PointOffsets"][s])
            out["points"].append(root["Points"][lo:lo + n])
            for name, ds in root["PointData"].items():
                off = int(steps["PointDataOffsets"][name][s])
                out.setdefault(name, []).append(ds[off:off + n])
    return times, out
