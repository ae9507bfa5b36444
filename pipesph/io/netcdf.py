"""Incremental, crash-tolerant NetCDF output, following the CF conventions.

Two writers, both appending one record per call along the unlimited dimension
``time`` and flushing the file after every record:

* :class:`SeriesWriter` -- scalar time series (energy terms, counters, ...):
  dimension and coordinate ``time``; every variable is ``(time,)``.
* :class:`ParticleWriter` -- per-particle snapshots: dimensions ``time``
  (unlimited) and ``particle``; coordinate ``time``; snapshot variables are
  ``(time, particle)``, per-record scalars (the step number) ``(time,)`` and
  static per-particle variables (the particle id, written once) ``(particle,)``.

The coordinate ``time`` has ``units = "s"``, ``standard_name = "time"``,
``axis = "T"``.  Both writers can reopen an existing file to resume a run
(``open_existing``), optionally discarding the records written after the restart
time.

File format and why
-------------------
The goal is that a run killed at *any* moment -- including ``SIGKILL`` in the
middle of a write -- leaves a file that ``xarray.open_dataset`` reads, holding
every record whose ``append`` had returned.  The files are therefore written in
the classic NetCDF **64-bit-offset** format (``NETCDF3_64BIT_OFFSET``, "CDF-2"),
not NetCDF-4/HDF5:

* In the classic format the number of records is one integer in the header
  (``numrecs``).  The library (opened without ``NC_SHARE``) writes it only on
  ``sync()``/``close()``, and ``sync()`` pushes the record data out before the
  header.  Data of an interrupted record lie beyond ``numrecs`` and are simply
  invisible; the header is always self-consistent, so the file is valid at
  every instant (the file on disk may be longer than ``numrecs`` implies,
  which readers accept).  The same property lets a reader open the file while
  the run is still writing it, and lets :meth:`SeriesWriter.open_existing`
  drop records by lowering ``numrecs`` in place.
* NetCDF-4 files are HDF5 files: appending to an unlimited dimension updates
  the dimension's size, chunk indices (B-trees) and object headers, which the
  HDF5 metadata cache writes to disk at times of its own choosing, independent
  of the order of the data writes.  ``H5Fflush`` makes the file consistent only
  at the instant it returns; a kill between two flushes can leave metadata that
  point at data never written, or metadata that disagree with each other (then
  the whole file fails to open).  HDF5's SWMR mode would avoid this, but
  netCDF-C does not expose it.

Experiment (the writers of this module, a child process appending a series
record and a 200,000-particle snapshot in a loop, ``SIGKILL`` at a random
moment after 1-30 reported records, then every record checked value by value
with xarray): ``NETCDF3_64BIT_OFFSET`` -- 0 bad files in 600+ kills (plus 40 at
640,000 particles); ``NETCDF4`` -- 3 bad files in 600 kills, each one a snapshot
file that opened fine but showed one record *beyond* the last completed one
whose ``time`` was set while its particle data were all zeros, i.e. silently
wrong data.  The test module repeats a short version of the classic-format
experiment (``test_sigkill_*``).

Consequences of the classic format and of the conventions (by design,
documented for the callers):

* No ``int64`` and no string variables.  Integer variables are ``int32``
  (``"dtype": "int32"``); values outside the int32 range raise ``ValueError``.
* Integer variables carry no ``_FillValue``, so ``xarray.open_dataset`` returns
  them as integers (a ``_FillValue`` would make xarray decode them to float64
  with NaN).  An integer variable that can be missing declares the code that
  stands for "none" (``"none": -1`` in its spec); the caller documents it in the
  variable's attributes (CF ``flag_values``/``flag_meanings``, or a
  ``valid_min`` above it).  A missing value of an integer variable without a
  ``none`` code raises ``ValueError``.  Float variables have ``_FillValue = NaN``.
* Global and variable attributes are text, int32 or float64 (or 1-D arrays of
  them): ``str`` is stored as text, ``float`` as float64, ``int`` as int32 when
  it fits (as text otherwise), ``bool`` as the int32 ``0``/``1``, a list or
  tuple of numbers as an int32 or float64 array.
* A dimension of length 0 would be a second unlimited dimension, so
  ``n_particles`` must be at least 1; one record of one variable must stay
  under 4 GiB (about 536 million float64 particles).
* Records are interleaved on disk (record *i* of every variable, then record
  *i+1*), so writing a snapshot row is one contiguous region of the file.

Durability: ``sync()`` hands the data to the operating system, which is all
that surviving a killed *process* needs.  Surviving a power loss or kernel crash
also needs ``fsync``; pass ``fsync=True`` to pay for that after every record.
"""
from __future__ import annotations

import contextlib
import errno
import math
import numbers
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Self

import netCDF4
import numpy as np

from .appending import AppendedFile, check_parent_dir, records_kept

__all__ = ["FORMAT", "INT32_FILL", "ParticleWriter", "SeriesWriter"]

#: The on-disk format of every file written here (see the module docstring).
FORMAT = "NETCDF3_64BIT_OFFSET"

#: netCDF's default int32 fill value (int32 variables here carry no ``_FillValue``: a value
#: equal to it is refused, so no reader mistakes a real value for a missing one).
INT32_FILL = int(netCDF4.default_fillvals["i4"])

#: Attributes of the coordinate ``time`` of both writers.
TIME_ATTRS = {"units": "s", "long_name": "time", "standard_name": "time", "axis": "T"}

_INT32_MIN = int(np.iinfo(np.int32).min)
_INT32_MAX = int(np.iinfo(np.int32).max)
#: Largest size in bytes of one record of one variable in the CDF-2 format.
_MAX_RECORD_BYTES = 2**32 - 4
_FLOAT_DTYPES = {"float64": np.dtype("float64"), "float32": np.dtype("float32")}
_VAR_DTYPES = {**_FLOAT_DTYPES, "int32": np.dtype("int32")}
_SPEC_KEYS = ("units", "long_name", "dtype", "none", "per")
#: What a ParticleWriter variable holds: one value per particle and record (the default), one
#: value per record (dims ``(time,)``), or one value per particle, written once (``(particle,)``).
_PER = ("particle", "record", "static")


# --------------------------------------------------------------------------- helpers


def update_global_attributes(path, attrs: Mapping[str, Any]) -> None:
    """Set global attributes of the NetCDF file at ``path`` (values as the writers store
    them) where they differ, on a copy renamed over the file, so that a kill meanwhile
    leaves the old file whole; an unreadable file is left alone (its writer reports it)."""
    import shutil

    path = Path(path)
    values = {str(k): _attr_value(str(k), v) for k, v in attrs.items()}
    try:
        with netCDF4.Dataset(path, "r") as ds:
            have = {k: ds.getncattr(k) for k in ds.ncattrs()}
    except OSError:
        return
    changed = {k: v for k, v in values.items()
               if k not in have or not np.array_equal(np.asarray(have[k]), np.asarray(v))}
    if not changed:
        return
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        shutil.copyfile(path, tmp)
        with netCDF4.Dataset(tmp, "a") as ds:
            for key, value in changed.items():
                ds.setncattr(key, value)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _attr_value(key: str, value: Any):
    """An attribute value the classic format can store: text, int32 or float64, or a 1-D
    array of numbers (booleans become the int32 0/1)."""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return np.int32(1 if value else 0)
    if isinstance(value, numbers.Integral):
        value = int(value)
        return np.int32(value) if _INT32_MIN <= value <= _INT32_MAX else str(value)
    if isinstance(value, numbers.Real):
        return np.float64(value)
    if isinstance(value, (list, tuple, np.ndarray)) and len(value) and all(
            isinstance(v, (numbers.Real, np.bool_)) for v in value):
        if all(isinstance(v, (numbers.Integral, np.bool_)) for v in value) and all(
                _INT32_MIN <= int(v) <= _INT32_MAX for v in value):
            return np.array([int(v) for v in value], np.int32)
        return np.array([float(v) for v in value], np.float64)
    raise TypeError(
        f"attribute {key!r}: values must be str, int, float or a list of numbers, not "
        f"{type(value).__name__}")


def _normalise_specs(variables: Mapping[str, Mapping[str, Any]], float_dtype: np.dtype,
                     reserved: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Validated copies of the variable specifications, each with a numpy ``dtype``."""
    if not isinstance(variables, Mapping):
        raise TypeError(f"variables must be a mapping name -> spec, not {type(variables).__name__}")
    out: dict[str, dict[str, Any]] = {}
    for name, spec in variables.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"variable names must be non-empty strings, got {name!r}")
        if name in reserved:
            raise ValueError(
                f"variable name {name!r} is reserved (it names a dimension/coordinate "
                f"the writer adds itself: {', '.join(reserved)})")
        if not isinstance(spec, Mapping):
            raise TypeError(f"variable {name!r}: spec must be a mapping, not {type(spec).__name__}")
        dtype_name = spec.get("dtype")
        if dtype_name is None:
            dtype = float_dtype
        else:
            if not isinstance(dtype_name, str):
                dtype_name = np.dtype(dtype_name).name
            if dtype_name not in _VAR_DTYPES:
                raise ValueError(
                    f"variable {name!r}: dtype {dtype_name!r} is not one of "
                    f"{', '.join(_VAR_DTYPES)} (the classic NetCDF format has no int64)")
            dtype = _VAR_DTYPES[dtype_name]
        none = spec.get("none")
        if none is not None:
            if dtype.kind != "i" or isinstance(none, bool) or not isinstance(
                    none, numbers.Integral) or not _INT32_MIN <= int(none) <= _INT32_MAX:
                raise ValueError(f"variable {name!r}: 'none' is the int32 code of a missing "
                                 f"value of an int32 variable, got {none!r}")
            none = int(none)
        per = spec.get("per", "particle")
        if per not in _PER:
            raise ValueError(f"variable {name!r}: 'per' must be one of {_PER}, got {per!r}")
        attrs = {"units": str(spec.get("units", "1")),
                 "long_name": str(spec.get("long_name", name))}
        for key, val in spec.items():
            if key not in _SPEC_KEYS:
                if key.startswith("_"):
                    raise ValueError(f"variable {name!r}: attribute {key!r} is reserved")
                attrs[key] = _attr_value(f"{name}.{key}", val)
        out[name] = {"dtype": dtype, "attrs": attrs, "none": none, "per": per}
    return out


def _numrecs_layout(path: str) -> tuple[int, str]:
    """Offset and struct format of ``numrecs`` in a classic NetCDF file's header."""
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic[:3] != b"CDF" or len(magic) < 4:
        raise ValueError(f"{path!r} is not a classic NetCDF file; cannot drop records in place")
    if magic[3] in (1, 2):
        return 4, ">i"
    if magic[3] == 5:
        return 4, ">q"
    raise ValueError(f"{path!r}: unknown classic NetCDF version byte {magic[3]}")


def _set_numrecs(path: str, old: int, new: int) -> None:
    """Lower the record count of a closed classic NetCDF file in place.

    One aligned write of the header's ``numrecs`` field: the records beyond
    *new* stay on disk but are no longer part of the dataset (exactly the
    state a kill in the middle of an append leaves behind).
    """
    offset, fmt = _numrecs_layout(path)
    size = struct.calcsize(fmt)
    with open(path, "r+b") as fh:
        fh.seek(offset)
        current = struct.unpack(fmt, fh.read(size))[0]
        if current != old:
            raise ValueError(
                f"{path!r}: header says {current} records, the library read {old}; "
                "refusing to edit it")
        fh.seek(offset)
        fh.write(struct.pack(fmt, new))
        fh.flush()
        os.fsync(fh.fileno())


# --------------------------------------------------------------------------- base class


class _RecordWriter(AppendedFile):
    """Shared machinery: a netCDF dataset whose variables all run along one
    unlimited dimension, written one record at a time and synced after each."""

    _time_name: str = "t"          # unlimited dimension and its coordinate
    _reserved: tuple[str, ...] = ("t",)

    # -- construction ----------------------------------------------------------------

    def _create(self, path, variables, attrs, dtype, extra_dims, var_dims,
                overwrite: bool, fsync: bool, static=None) -> None:
        path = os.fspath(path)
        try:
            float_dtype = _FLOAT_DTYPES.get(np.dtype(dtype).name) if dtype is not None else None
        except TypeError:
            float_dtype = None
        if float_dtype is None:
            raise ValueError(f"dtype must be 'float64' or 'float32', got {dtype!r}")
        specs = _normalise_specs(variables, float_dtype, self._reserved)
        for name, spec in specs.items():
            if spec["per"] not in var_dims:
                raise ValueError(f"variable {name!r}: 'per' = {spec['per']!r} is not possible in "
                                 f"a {type(self).__name__} file")
        static = dict(static or {})
        static_rows = {}
        for name, spec in specs.items():
            if spec["per"] == "static":
                if name not in static:
                    raise ValueError(f"variable {name!r} is static: give its values (static=)")
                n = dict(extra_dims)["particle"]
                static_rows[name] = _row_for(name, spec["dtype"], n, static.pop(name),
                                             spec["none"])
        if static:
            raise KeyError(f"static values for {', '.join(map(repr, static))}, which are not "
                           "static variables")
        if attrs is None:
            attrs = {}
        if not isinstance(attrs, Mapping):
            raise TypeError(f"attrs must be a mapping, not {type(attrs).__name__}")
        global_attrs = {str(k): _attr_value(str(k), v) for k, v in attrs.items()}
        row = int(np.prod([n for _, n in extra_dims], dtype=np.int64))
        for name, spec in specs.items():
            if row * spec["dtype"].itemsize > _MAX_RECORD_BYTES:
                raise ValueError(
                    f"variable {name!r}: one record would take {row * spec['dtype'].itemsize} "
                    f"bytes, over the {_MAX_RECORD_BYTES} the {FORMAT} format allows")
        check_parent_dir(path, "NetCDF")
        if not overwrite and os.path.exists(path):
            raise FileExistsError(errno.EEXIST, "NetCDF file exists (overwrite=False)", path)

        ds = netCDF4.Dataset(path, "w", format=FORMAT, clobber=True)
        try:
            ds.set_fill_off()   # every record is written in full; no need to pre-fill it
            for key, val in global_attrs.items():
                try:
                    ds.setncattr(key, val)
                except Exception as exc:
                    raise ValueError(
                        f"{path!r}: cannot write global attribute {key!r}: {exc}") from exc
            ds.createDimension(self._time_name, None)
            for dim, size in extra_dims:
                ds.createDimension(dim, size)
            tvar = ds.createVariable(self._time_name, "f8", (self._time_name,))
            tvar.setncatts(TIME_ATTRS)
            for name, spec in specs.items():
                # no _FillValue on integers: xarray would decode them to float64 (see above)
                fill = False if spec["dtype"].kind == "i" else np.nan
                attrs = dict(spec["attrs"])
                if spec["none"] is not None:
                    attrs["none_value"] = np.int32(spec["none"])
                try:
                    var = ds.createVariable(name, spec["dtype"], var_dims[spec["per"]],
                                            fill_value=fill)
                    var.setncatts(attrs)
                except Exception as exc:
                    raise ValueError(f"{path!r}: cannot define variable {name!r}: {exc}") from exc
            ds.set_auto_maskandscale(False)
            for name, row in static_rows.items():
                ds.variables[name][:] = row
            ds.sync()   # an empty but valid file exists from now on
        except BaseException:
            ds.close()
            raise
        self._attach(path, ds, 0, fsync)

    @classmethod
    def open_existing(cls, path, after_time: float | None = None, *,
                      fsync: bool = False) -> Self:
        """Reopen a file this class wrote, to append more records (resuming a run).

        Without *after_time* the next append goes after the last record.  With
        it, the records with ``time > after_time`` (the first such record and every
        record after it) are dropped from the file at once, so the next append
        overwrites the first of them and the file never mixes the old run's
        later records with the resumed run's.
        """
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(errno.ENOENT, "no NetCDF file to resume", path)
        with netCDF4.Dataset(path, "r") as ds:
            cls._check_layout(path, ds)
            tvar = ds.variables[cls._time_name]
            tvar.set_auto_maskandscale(False)
            times = np.asarray(tvar[:], dtype=np.float64)
            is_classic = ds.data_model.startswith("NETCDF3")
        n = len(times)
        keep = records_kept(times, after_time)
        if keep < n:
            if not is_classic:
                raise ValueError(f"{path!r} is not a classic NetCDF file; cannot drop records")
            _set_numrecs(path, n, keep)
        ds = netCDF4.Dataset(path, "a")
        try:
            ds.set_fill_off()
            ds.set_auto_maskandscale(False)
        except BaseException:
            ds.close()
            raise
        self = cls.__new__(cls)
        self._attach(path, ds, keep, fsync)
        return self

    @classmethod
    def _check_layout(cls, path: str, ds) -> None:
        raise NotImplementedError

    def _attach(self, path: str, ds, n_records: int, fsync: bool) -> None:
        self._path = path
        self._ds = ds
        self._records = n_records
        self._fsync = fsync
        self._open_fd()
        self._tvar = ds.variables[self._time_name]
        self._vars = {name: var for name, var in ds.variables.items()
                      if name != self._time_name and name not in ds.dimensions
                      and self._time_name in var.dimensions}
        self._dtypes = {name: var.dtype for name, var in self._vars.items()}
        self._none = {name: (int(var.getncattr("none_value"))
                             if "none_value" in var.ncattrs() else None)
                      for name, var in self._vars.items()}
        self._closed = False
        self._after_attach()

    def _after_attach(self) -> None:
        """What a writer sets up once its dataset is open (made or reopened)."""

    # -- properties ------------------------------------------------------------------

    @property
    def n_records(self) -> int:
        """Number of records in the file (the index the next append writes)."""
        return self._records

    @property
    def variables(self) -> dict[str, dict[str, str]]:
        """Name -> ``{"units", "long_name", "dtype"}`` (plus ``"none"`` where set) of the
        variables written with every record."""
        out = {}
        for name, var in self._vars.items():
            out[name] = {"units": str(var.getncattr("units")) if "units" in var.ncattrs() else "",
                         "long_name": (str(var.getncattr("long_name"))
                                       if "long_name" in var.ncattrs() else name),
                         "dtype": self._dtypes[name].name}
            if self._none[name] is not None:
                out[name]["none"] = self._none[name]
        return out

    # -- writing ---------------------------------------------------------------------

    def _check_names(self, values: Mapping[str, Any]) -> None:
        if not isinstance(values, Mapping):
            raise TypeError(f"values must be a mapping name -> value, not {type(values).__name__}")
        unknown = [name for name in values if name not in self._vars]
        if unknown:
            raise KeyError(
                f"unknown variable(s) {', '.join(map(repr, unknown))} for {self._path!r}; "
                f"known: {', '.join(self._vars) or '(none)'}")

    def _sync_file(self) -> None:
        self._ds.sync()

    def _close_file(self) -> None:
        self._ds.close()


def _missing_int(name: str, none: int | None) -> np.ndarray:
    if none is None:
        raise ValueError(f"variable {name!r} is int32 without a 'none' code; a value is missing "
                         "(declare the code that stands for none, e.g. \"none\": -1)")
    return np.array([none], np.int32)


def _scalar_for(name: str, dtype: np.dtype, value: Any, none: int | None = None):
    """*value* as a 1-element array of *dtype*, ``None``/NaN meaning missing (NaN for floats,
    the code *none* for int32)."""
    if dtype.kind == "f":
        if value is None:
            return np.full(1, np.nan, dtype)
        try:
            return np.array([float(value)], dtype=dtype)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"variable {name!r}: expected a number, got {value!r}") from exc
    # int32
    if value is None:
        return _missing_int(name, none)
    if isinstance(value, (numbers.Integral, np.bool_)):
        ival = int(value)
    else:
        try:
            fval = float(value)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"variable {name!r}: expected an integer, got {value!r}") from exc
        if math.isnan(fval):
            return _missing_int(name, none)
        if not math.isfinite(fval) or fval != int(fval):
            raise ValueError(f"variable {name!r} is int32; got the non-integer {value!r}")
        ival = int(fval)
    if not (_INT32_MIN <= ival <= _INT32_MAX) or ival == INT32_FILL:
        raise ValueError(
            f"variable {name!r} is int32; {ival} is out of range or equals netCDF's int fill "
            f"value {INT32_FILL} (the classic NetCDF format has no int64; store it as float64)")
    if none is not None and ival == none:
        raise ValueError(f"variable {name!r}: {ival} is its 'none' code, not a value")
    return np.array([ival], np.int32)


def _row_for(name: str, dtype: np.dtype, n: int, value: Any,
             none: int | None = None) -> np.ndarray:
    """*value* as a contiguous ``(n,)`` array of *dtype*; NaN -> the code *none* for int32."""
    arr = np.asarray(value)
    if arr.shape != (n,):
        raise ValueError(f"variable {name!r}: expected shape ({n},), got {arr.shape}")
    if dtype.kind == "f":
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"variable {name!r}: expected numbers, got dtype {arr.dtype}")
        return np.ascontiguousarray(arr, dtype=dtype)
    # int32
    if arr.dtype.kind in "bui":
        if arr.dtype.kind != "b" and n and (
                int(arr.min()) < _INT32_MIN or int(arr.max()) > _INT32_MAX):
            raise ValueError(f"variable {name!r} is int32; values out of range")
        if none is not None and n and arr.dtype.kind != "b" and np.any(arr == none):
            raise ValueError(f"variable {name!r}: {none} is its 'none' code, not a value")
        return np.ascontiguousarray(arr, dtype=np.int32)
    if arr.dtype.kind == "f":
        missing = np.isnan(arr)
        filled = np.where(missing, 0.0, arr)
        if not np.all(np.isfinite(filled)) or np.any(filled != np.trunc(filled)) or (
                n and (filled.min() < _INT32_MIN or filled.max() > _INT32_MAX)):
            raise ValueError(f"variable {name!r} is int32; got non-integer or out-of-range values")
        out = filled.astype(np.int32)
        if missing.any():
            out[missing] = _missing_int(name, none)[0]
        return out
    raise TypeError(f"variable {name!r}: expected integers, got dtype {arr.dtype}")


# --------------------------------------------------------------------------- writers


class SeriesWriter(_RecordWriter):
    """Time series, one record per call: coordinate ``time`` along the unlimited dim ``time``.

    Parameters
    ----------
    path:
        File to create (replaced if it exists, unless ``overwrite=False``).
    variables:
        ``name -> {"units": str, "long_name": str, "dtype": "float64"|"float32"|"int32",
        "none": int}``; ``dtype`` is optional (default: the writer's *dtype*; an
        explicit ``"float64"`` stays float64 in a float32 writer); ``units``
        defaults to ``"1"`` and ``long_name`` to the name; ``none`` (int32 only)
        is the code written for a missing value (stored as the attribute
        ``none_value``); further keys become variable attributes (CF
        ``standard_name``, ``flag_values``, ...).  ``time`` (units ``s``,
        standard_name ``time``) is added by the writer and must not be listed.
    attrs:
        Global attributes (``Conventions``, ``title``, ``history``, the resolved
        pipeline as TOML text, ...).
    dtype:
        ``"float64"`` or ``"float32"``: storage of the float variables without an
        explicit ``dtype``.  ``time`` is always float64.
    overwrite:
        ``False`` refuses to replace an existing file (``FileExistsError``).
    fsync:
        Also ``fsync`` after every record (survives power loss, costs time).

    Every :meth:`append` writes one record and syncs the file, so the file on
    disk is always valid and holds every completed record, whenever the
    process dies.
    """

    _time_name = "time"
    _reserved = ("time",)

    def __init__(self, path, variables: dict[str, dict], attrs: dict[str, str] | None = None,
                 dtype="float64", *, overwrite: bool = True, fsync: bool = False):
        self._closed = True   # until the file exists
        self._create(path, variables, attrs, dtype, extra_dims=(),
                     var_dims={"particle": ("time",), "record": ("time",)},
                     overwrite=overwrite, fsync=fsync)

    @classmethod
    def _check_layout(cls, path: str, ds) -> None:
        dim = ds.dimensions.get("time")
        if dim is None or not dim.isunlimited() or "time" not in ds.variables:
            raise ValueError(
                f"{path!r} is not a SeriesWriter file (no unlimited 'time' coordinate)")
        for name, var in ds.variables.items():
            if var.dimensions != ("time",):
                raise ValueError(
                    f"{path!r}: variable {name!r} has dimensions {var.dimensions}, "
                    "not ('time',); not a SeriesWriter file")

    def _after_attach(self) -> None:
        # Writing a scalar through netCDF4's slicing costs ~100 us of Python per
        # variable; Variable._put (what slicing ends in) costs ~10 us.  Use it
        # while it behaves as expected, fall back to slicing otherwise.
        self._fast = hasattr(netCDF4.Variable, "_put")
        self._one = np.ones(1, dtype=np.intp)

    def _put(self, var, index: int, data: np.ndarray) -> None:
        if self._fast:
            try:
                var._put(data, np.array([index], dtype=np.intp), self._one, self._one)
                return
            except (AttributeError, TypeError):
                self._fast = False
        var[index] = data[0]

    def append(self, time: float, values: dict[str, float]) -> None:
        """Write the record at *time* with *values* and sync the file.

        Names missing from *values* (or given as ``None``/NaN) are written as
        NaN (float variables) or the variable's ``none`` code (int32; without
        one, ``ValueError``); an unknown name raises ``KeyError`` naming it,
        before anything is written.
        """
        self._check_open()
        self._check_names(values)
        rows = [(var, _scalar_for(name, self._dtypes[name], values.get(name), self._none[name]))
                for name, var in self._vars.items()]
        tval = np.array([float(time)], dtype=np.float64)
        i = self._records
        for var, data in rows:
            self._put(var, i, data)
        self._put(self._tvar, i, tval)
        self._flush()
        self._records = i + 1


class ParticleWriter(_RecordWriter):
    """Snapshots: dims (``time`` unlimited, ``particle``); coordinate ``time``.

    Parameters are as for :class:`SeriesWriter`, plus *n_particles* (>= 1), the
    length of the ``particle`` dimension, and *static*.  A variable's spec may
    say where it lives with ``"per"``: ``"particle"`` (the default: one value per
    particle and snapshot, dims ``(time, particle)``), ``"record"`` (one value
    per snapshot, ``(time,)``: the step number) or ``"static"`` (one value per
    particle, written once, ``(particle,)``: the particle id); *static* gives the
    values of the static variables.  ``time`` is always float64.

    Every :meth:`append` writes whole rows (one contiguous region of the file
    per variable) and syncs, so the file on disk is always valid and holds every
    completed snapshot.
    """

    _time_name = "time"
    _reserved = ("time", "particle")

    def __init__(self, path, n_particles: int, variables: dict[str, dict],
                 attrs: dict[str, str] | None = None, dtype="float64", *,
                 static: dict | None = None, overwrite: bool = True, fsync: bool = False):
        self._closed = True
        if isinstance(n_particles, bool) or not isinstance(n_particles, numbers.Integral) \
                or n_particles < 1:
            raise ValueError(
                f"n_particles must be an integer >= 1 (a 0-length NetCDF-3 dimension would be "
                f"unlimited), got {n_particles!r}")
        self._create(path, variables, attrs, dtype, extra_dims=(("particle", int(n_particles)),),
                     var_dims={"particle": ("time", "particle"), "record": ("time",),
                               "static": ("particle",)},
                     overwrite=overwrite, fsync=fsync, static=static)

    @classmethod
    def _check_layout(cls, path: str, ds) -> None:
        tdim = ds.dimensions.get("time")
        if (tdim is None or not tdim.isunlimited() or "time" not in ds.variables
                or "particle" not in ds.dimensions):
            raise ValueError(
                f"{path!r} is not a ParticleWriter file (no unlimited 'time' coordinate "
                "and 'particle' dimension)")
        allowed = (("time", "particle"), ("time",), ("particle",))
        for name, var in ds.variables.items():
            if var.dimensions not in allowed or (name == "time"
                                                 and var.dimensions != ("time",)):
                raise ValueError(
                    f"{path!r}: variable {name!r} has dimensions {var.dimensions}, "
                    f"not one of {allowed}; not a ParticleWriter file")

    def _after_attach(self) -> None:
        self._n_particles = len(self._ds.dimensions["particle"])
        self._per_record = {name for name, var in self._vars.items()
                            if var.dimensions == ("time",)}

    @property
    def n_particles(self) -> int:
        return self._n_particles

    def append(self, time: float, values: dict[str, np.ndarray]) -> None:
        """Write the snapshot at *time* and sync the file.

        Each per-particle value must have shape ``(n_particles,)``, each
        per-record value be a number; values are cast to the variable's dtype.
        A missing value (a variable left out of *values*, ``None``, NaN) is NaN
        for floats and the variable's ``none`` code for int32 (without one,
        ``ValueError``); an unknown name raises ``KeyError`` naming it, before
        anything is written.
        """
        self._check_open()
        self._check_names(values)
        n = self._n_particles
        tval = float(time)
        rows = []
        for name, var in self._vars.items():
            value = values.get(name)
            dtype, none = self._dtypes[name], self._none[name]
            if name in self._per_record:
                rows.append((var, _scalar_for(name, dtype, value, none)[0]))
                continue
            if value is None:
                row = (np.full(n, np.nan, dtype) if dtype.kind == "f"
                       else np.full(n, _missing_int(name, none)[0], np.int32))
            else:
                row = _row_for(name, dtype, n, value, none)
            rows.append((var, row))
        i = self._records
        for var, row in rows:
            if var.ndim == 1:
                var[i] = row
            else:
                var[i, :] = row
        self._tvar[i] = tval
        self._flush()
        self._records = i + 1
