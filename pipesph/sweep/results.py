"""``sweep.nc``: the sweep's results as one xarray Dataset, and :func:`open_sweep`.

One dimension per axis, named after it (a zip group shares one, named after the group or its
axes joined by ``_``), coordinates holding the values, one variable per summary (with
``units`` and ``long_name``), ``status`` and ``message`` per point and ``point`` (the point's
folder under ``points/``). Rewritten atomically after every finished point, so it can be
opened while the sweep runs (unfinished points have status ``pending`` and NaN summaries).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .summary import (
    ANALYTIC,
    REFERENCE,
    RUN_STATUS,
    SAMPLED,
    SUMMARIES,
    final_state,
    velocity_error,
)

SWEEP_NC = "sweep.nc"
POINTS = "points"
REFERENCE_DIR = "reference"
STATUS_DOC = ("ok: finished; diverged: the run stopped itself as unstable (exit status 3); "
              "failed: an error (see message); invalid: the pipeline was rejected; "
              "pending: not finished yet")


def build_dataset(sweep, records: dict, reference_errors: dict | None = None):
    """The Dataset of ``sweep`` from the points' status records ({name: record or None})."""
    import xarray as xr

    from .. import __version__

    dims = [d.name for d in sweep.dims]
    shape = sweep.shape
    coords = {}
    for name, (dim, values, attrs) in sweep.coords.items():
        coords[name] = xr.Variable((dim,), np.asarray(values), attrs)
    data = {}

    def put(name, attrs, extra_dims=(), extra_shape=()):
        arr = np.full(shape + extra_shape, np.nan)
        data[name] = (arr, attrs, extra_dims)
        return arr

    for name, (units, long_name) in SUMMARIES.items():
        put(name, {"units": units, "long_name": long_name})
    present = {k for r in records.values() if r for k in r.get("summary", {})}
    for name, (units, long_name) in ANALYTIC.items():
        if name in present:
            put(name, {"units": units, "long_name": long_name})
    if sweep.sample_t:
        for name, (units, long_name) in SAMPLED.items():
            put(name, {"units": units, "long_name": long_name}, ("sample_t",),
                (len(sweep.sample_t),))
    if sweep.reference is not None:
        for name, (units, long_name) in REFERENCE.items():
            put(name, {"units": units, "long_name": long_name})
    status = np.full(shape, "pending", dtype=object)
    message = np.full(shape, "", dtype=object)
    point = np.full(shape, "", dtype=object)
    run_status = np.full(shape, "none", dtype=object)
    for p in sweep.points:
        point[p.index] = p.name
        rec = records.get(p.name)
        if rec:
            run_status[p.index] = rec.get("summary", {}).get(RUN_STATUS[0]) or \
                ("running" if rec.get("status") == "running" else "none")
        if not rec or rec.get("status") == "running":
            continue
        status[p.index] = rec.get("status", "pending")
        message[p.index] = rec.get("message", "")
        summary = rec.get("summary", {})
        for name, (arr, _, _) in data.items():
            value = summary.get(name)
            if value is None:
                continue
            try:
                arr[p.index] = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                pass
        if reference_errors and p.name in reference_errors and "u_error" in data:
            data["u_error"][0][p.index] = reference_errors[p.name]
    variables = {name: xr.Variable(tuple(dims) + extra, arr, attrs)
                 for name, (arr, attrs, extra) in data.items()}
    variables["status"] = xr.Variable(dims, status.astype(str), {"long_name": "state of the "
                                      "point", "flag_meanings": STATUS_DOC})
    variables["message"] = xr.Variable(dims, message.astype(str),
                                       {"long_name": "why the point failed or diverged"})
    variables[RUN_STATUS[0]] = xr.Variable(dims, run_status.astype(str),
                                           {"long_name": RUN_STATUS[1]})
    variables["point"] = xr.Variable(dims, point.astype(str), {
        "long_name": f"the point's folder under {POINTS}/ (its series.nc, particles.nc, "
                     f"pipeline.resolved.toml, status.json)"})
    if sweep.sample_t:
        coords["sample_t"] = xr.Variable(("sample_t",), np.asarray(sweep.sample_t, float),
                                         {"units": "s", "long_name": "sampled time"})
    counts = {s: int((status == s).sum()) for s in ("ok", "diverged", "failed", "invalid",
                                                     "pending")}
    import json

    attrs = {"title": f"pipesph sweep {sweep.name}", "sweep_file": str(sweep.display),
             "sweep": sweep.text, "description": sweep.description,
             "pipeline": sweep.pipeline or "", "modifiers": " ".join(sweep.modifiers),
             "fixed": json.dumps(sweep.fixed),
             "pipesph_version": __version__, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
             "n_points": len(sweep.points),
             **{f"n_{k}": v for k, v in counts.items()}}
    if sweep.reference is not None:
        attrs["reference"] = f"{REFERENCE_DIR}/ ({sweep.reference.pipeline}, " + \
            ", ".join(f"{k} = {v!r}" for k, v in sweep.reference.overrides.items()) + ")"
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def write_dataset(ds, out_dir) -> Path:
    """Write ``sweep.nc`` atomically (a temporary file renamed over the old one)."""
    out = Path(out_dir) / SWEEP_NC
    tmp = out.with_name(f".{SWEEP_NC}.{os.getpid()}.tmp")
    encoding = {name: {"zlib": False} for name in ds.data_vars}
    ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)
    os.replace(tmp, out)
    return out


def reference_errors(sweep, out_dir, records: dict, ref_rec: dict | None,
                     cache: dict) -> dict:
    """u_error of every finished point against the reference run (cached by status time)."""
    if sweep.reference is None:
        return {}
    out_dir = Path(out_dir)
    if not ref_rec or ref_rec.get("status") != "ok":
        return {}
    key = ("__reference__", ref_rec.get("finished"))
    if cache.get("__key__") != key:
        cache.clear()
        cache["__key__"] = key
        cache["__state__"] = final_state(out_dir / REFERENCE_DIR)
    ref = cache["__state__"]
    errors = {}
    for p in sweep.points:
        rec = records.get(p.name)
        if not rec or rec.get("status") != "ok":
            continue
        k = (p.name, rec.get("finished"))
        if k not in cache:
            cache[k] = velocity_error(final_state(out_dir / POINTS / p.name), ref)
        errors[p.name] = cache[k]
    return errors


# --- reading ---------------------------------------------------------------------------------

def open_sweep(folder, series: bool = False, t=None):
    """The Dataset of the sweep in ``folder`` (its ``sweep.nc``, loaded into memory).

    With ``series=True`` returns ``(summary, series)``: ``series`` holds every point's per-step
    series (``series.nc``) on one time axis ``time``, with the sweep's dimensions in front:
    by default ``t`` is the union of all points' record times (each point's records at their
    own times, NaN elsewhere); with ``t`` an array, every series is interpolated linearly
    onto it (NaN outside a point's records).
    """
    import xarray as xr

    folder = Path(folder)
    path = folder / SWEEP_NC
    if not path.exists():
        from ..engine.errors import PipelineError

        raise PipelineError(f"not a sweep folder (no {SWEEP_NC})", file=str(folder))
    with xr.open_dataset(path) as ds:
        summary = ds.load()
    if not series:
        return summary
    return summary, _aligned_series(folder, summary, t)


def _aligned_series(folder: Path, summary, t):
    import xarray as xr

    from .summary import TIME_NAMES, as_float, read_series

    dims = [d for d in summary["point"].dims]
    shape = summary["point"].shape
    loaded = {}
    tname = "time"
    for index in np.ndindex(*shape):
        name = str(summary["point"].values[index])
        ds = read_series(folder / POINTS / name) if name else None
        if ds is None:
            continue
        found = next((n for n in TIME_NAMES if n in ds.coords), None)
        if found is not None and ds.sizes.get(ds[found].dims[0], 0):
            loaded[index] = (ds, found)
            tname = found
    if t is None:
        times = np.unique(np.concatenate([ds[n].values for ds, n in loaded.values()])) \
            if loaded else np.zeros(0)
        interpolate = False
    else:
        times = np.asarray(t, dtype=float)
        interpolate = True
    names, attrs = [], {}
    for ds, n in loaded.values():
        for name in ds.data_vars:
            if ds[name].dims == ds[n].dims and name not in names:
                names.append(name)
                attrs[name] = {k: v for k, v in ds[name].attrs.items()
                               if k in ("units", "long_name", "standard_name")}
    arrays = {name: np.full(shape + (len(times),), np.nan) for name in names}
    for index, (ds, n) in loaded.items():
        tt = ds[n].values
        for name in names:
            if name not in ds:
                continue
            v = as_float(ds[name].values, ds[name].attrs)
            if interpolate:
                arrays[name][index] = np.interp(times, tt, v, left=np.nan, right=np.nan)
            else:
                arrays[name][index][np.searchsorted(times, tt)] = v
    coords = {name: summary.coords[name] for name in summary.coords if name != "sample_t"}
    coords[tname] = xr.Variable((tname,), times, {"units": "s", "long_name": "time"})
    data = {name: (tuple(dims) + (tname,), arrays[name], attrs[name]) for name in names}
    return xr.Dataset(data, coords=coords, attrs={"title": "per-step series of the sweep's "
                                                           "points on a common time axis"})
