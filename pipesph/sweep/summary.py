"""Per-run summaries: one number per point, computed from the point's own files.

Every value is read from the point's ``series.nc`` (and, for the analytic and reference
errors, its final ``checkpoint.h5``) and its ``pipeline.resolved.toml``, so a summary can
always be recomputed from the folder.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

NAN = float("nan")

# name -> (units, long_name); the order is the order in sweep.nc
SUMMARIES: dict[str, tuple[str, str]] = {
    "max_abs_dE_total_star": ("1", "max |E_total - E_total(0)| / E_k(0) over the run (Eq. 60)"),
    "final_dE_total_star": ("1", "(E_total - E_total(0)) / E_k(0) at the end (Eq. 60)"),
    "final_dE_k_star": ("1", "(E_k - E_k(0)) / E_k(0) at the end (Eq. 60)"),
    "max_R_dt_star": ("1", "max |R_Dt| L / (c0 E_k(0)) over the run (Eq. 61)"),
    "max_R_gradgamma_star": ("1", "max |R_gradgamma| L / (c0 E_k(0)) over the run (Eq. 61)"),
    "n_evals_total": ("1", "rate evaluations of the scheme over the run (not counting the "
                           "analysis' nor the initial one)"),
    "evals_per_unit_time": ("1", "rate evaluations of the scheme per unit of t c0 / L"),
    "wall_s": ("s", "wall time of the point's run (its last attempt)"),
    "steps": ("1", "completed time steps"),
    "t_final": ("s", "time reached"),
}
# the run's own status (its run.json), a string beside the numbers
RUN_STATUS = ("run_status", "the run's own status (run.json): finished; diverged, interrupted, "
                            "failed: stopped before t_end; running: killed or still running; "
                            "none: never started")
# only where the case has an analytic solution (the Taylor-Green vortex)
ANALYTIC: dict[str, tuple[str, str]] = {
    "Ek_decay_error": ("1", "|E_k/E_k(0) - exp(-4 nu k^2 t)| / (1 - exp(-4 nu k^2 t)) at the "
                            "end: error of the kinetic-energy decay against the analytic one"),
    "u_L1_error": ("1", "mean L1 |u - u_exact| / mean L1 |u_exact| at the end, the analytic "
                        "velocity at the particles' positions"),
}
# with [sweep] sample_t: these series at the sampled times (dimension sample_t)
SAMPLED: dict[str, tuple[str, str]] = {
    "dE_total_star_at": ("1", "(E_total - E_total(0)) / E_k(0) at the time sample_t"),
    "dE_k_star_at": ("1", "(E_k - E_k(0)) / E_k(0) at the time sample_t"),
}
# with a [reference] run
REFERENCE: dict[str, tuple[str, str]] = {
    "u_error": ("1", "mean |u - u_ref| / mean |u_ref| at the end, particles matched by id, "
                     "against the reference run"),
}


def resolved_parameters(folder: Path) -> dict:
    """The point's top-level parameters (expressions evaluated); {} if there is no file."""
    path = Path(folder) / "pipeline.resolved.toml"
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    from ..engine.pipeline_parameters import parameter_values

    try:
        return parameter_values({"parameters": doc.get("parameters", {}),
                                 "sources": [str(path)]})
    except Exception:  # noqa: BLE001 - a summary never fails a point
        return {}


def _resolved_doc(folder: Path) -> dict:
    try:
        return tomllib.loads((Path(folder) / "pipeline.resolved.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def _max_abs(ds, name: str) -> float:
    if ds is None or name not in ds:
        return NAN
    v = np.abs(ds[name])
    return float(np.nanmax(v)) if np.isfinite(v).any() else NAN


def _last(ds, name: str) -> float:
    if ds is None or name not in ds or len(ds[name]) == 0:
        return NAN
    return float(ds[name][-1])


def value_at(ds, name: str, t: float) -> float:
    """``ds[name]`` at the record nearest to time t; NaN if none is within half a step."""
    if ds is None or name not in ds or len(ds.get("t", ())) == 0:
        return NAN
    times = ds["t"]
    k = int(np.argmin(np.abs(times - t)))
    step = float(ds["dt"][-1]) if "dt" in ds else 0.0
    if abs(times[k] - t) > 0.51 * step:
        return NAN
    return float(ds[name][k])


TIME_NAMES = ("time", "t")   # the series' record coordinate (``time``; ``t`` in pre-0.2 files)


def missing_codes(attrs) -> list[float]:
    """Values that stand for "none" in an integer variable: a CF flag whose meaning is
    ``none``/``missing``, and ``missing_value``."""
    codes = []
    values, meanings = attrs.get("flag_values"), attrs.get("flag_meanings")
    if values is not None and isinstance(meanings, str):
        for value, meaning in zip(np.atleast_1d(values), meanings.split()):
            if meaning.lower() in ("none", "missing", "not_applicable", "undefined"):
                codes.append(float(value))
    if attrs.get("missing_value") is not None:
        codes.extend(float(v) for v in np.atleast_1d(attrs["missing_value"]))
    return codes


def as_float(values, attrs) -> np.ndarray:
    """A series variable as floats, with NaN for missing values (fill values, "none" codes,
    values below ``valid_min``)."""
    v = np.ma.filled(np.ma.asarray(values, dtype=float), np.nan)
    for code in missing_codes(attrs):
        v[v == code] = np.nan
    if attrs.get("valid_min") is not None:
        with np.errstate(invalid="ignore"):
            v[v < float(np.atleast_1d(attrs["valid_min"])[0])] = np.nan
    return v


def read_arrays(folder: Path) -> dict | None:
    """The per-step records of ``series.nc`` as {name: float array}, the times under ``t``
    (whatever the file calls them); None if there is no readable file. (netCDF4 directly: a
    worker need not import xarray.)"""
    import netCDF4

    path = Path(folder) / "series.nc"
    if not path.exists():
        return None
    try:
        with netCDF4.Dataset(path) as nc:
            tname = next((n for n in TIME_NAMES if n in nc.variables), None)
            if tname is None:
                return None
            dims = nc.variables[tname].dimensions
            out = {}
            for name, var in nc.variables.items():
                if var.dimensions == dims:
                    attrs = {k: var.getncattr(k) for k in var.ncattrs()}
                    out["t" if name == tname else name] = as_float(var[:], attrs)
            return out
    except (OSError, RuntimeError, ValueError, KeyError):
        return None


def _read_optional(folder, name: str, reader):
    """``reader(folder / name)``, or None when the file is missing or unreadable (a summary
    leaves NaNs rather than failing the point)."""
    path = Path(folder) / name
    if not path.exists():
        return None
    try:
        return reader(path)
    except Exception:  # noqa: BLE001
        return None


def read_series(folder: Path):
    """``series.nc`` as an xarray Dataset (loaded), or None."""
    import xarray as xr

    def load(path):
        with xr.open_dataset(path) as ds:
            return ds.load()

    return _read_optional(folder, "series.nc", load)


def summarize(folder, wall_s: float, sample_t=(), finished: bool = True) -> dict:
    """The summaries of the point in ``folder`` (NaN where a quantity is missing);
    ``finished``: the run reached its end (its checkpoint holds the final state)."""
    folder = Path(folder)
    ds = read_arrays(folder)
    params = resolved_parameters(folder)
    out = {name: NAN for name in SUMMARIES}
    out["wall_s"] = float(wall_s)
    out["max_abs_dE_total_star"] = _max_abs(ds, "dE_total_star")
    out["final_dE_total_star"] = _last(ds, "dE_total_star")
    out["final_dE_k_star"] = _last(ds, "dE_k_star")
    out["max_R_dt_star"] = _max_abs(ds, "R_dt_star")
    out["max_R_gradgamma_star"] = _max_abs(ds, "R_gradgamma_star")
    out["steps"] = _last(ds, "step")
    out["t_final"] = _last(ds, "t")
    if ds is not None and "n_evals" in ds:
        out["n_evals_total"] = float(np.nansum(ds["n_evals"]))
        c0, length = params.get("c0"), params.get("L")
        t = out["t_final"]
        if isinstance(c0, (int, float)) and isinstance(length, (int, float)) and t > 0:
            out["evals_per_unit_time"] = out["n_evals_total"] / (t * c0 / length)
    if sample_t:
        out["dE_total_star_at"] = [value_at(ds, "dE_total_star", t) for t in sample_t]
        out["dE_k_star_at"] = [value_at(ds, "dE_k_star", t) for t in sample_t]
    out.update(analytic_errors(folder, ds, params, finished))
    out[RUN_STATUS[0]] = run_status(folder)
    return out


def run_status(folder) -> str:
    """``status`` of the run's ``run.json`` (``none`` without one)."""
    from ..api import read_summary

    status = (read_summary(folder) or {}).get("status")
    return status if isinstance(status, str) and status else "none"


# --- cases with an analytic solution ---------------------------------------------------------

def _tool_values(doc: dict, tool: str, params: dict) -> dict | None:
    """Parameter values of the first entry running ``tool`` in a resolved pipeline (with the
    tool's defaults for what the entry leaves out); None if no entry runs it."""
    from ..engine.pipeline_parameters import substitute
    from ..engine.registry import get_registry

    stack = list(doc.get("tools", [])) + [e for b in doc.get("blocks", {}).values() for e in b]
    while stack:
        entry = stack.pop(0)
        stack.extend(entry.get("body", []))
        if entry.get("tool") != tool:
            continue
        try:
            declared = get_registry().tool(tool).parameters()
        except KeyError:
            declared = {}
        values = {k: p.default for k, p in declared.items() if not p.required}
        for key, raw in entry.items():
            if key in ("id", "tool", "body", "enabled", "doc"):
                continue
            values[key] = substitute(raw, params, file="", tool=entry.get("id", ""), key=key)
        return values
    return None


def analytic_errors(folder: Path, ds, params: dict, finished: bool = True) -> dict:
    """Errors against the analytic solution, for cases that have one (the Taylor-Green
    vortex: the kinetic-energy decay and the velocity field)."""
    doc = _resolved_doc(folder)
    try:
        case = _tool_values(doc, "case.taylor_green", params)
    except Exception:  # noqa: BLE001
        case = None
    if case is None:
        return {}
    out = {name: NAN for name in ANALYTIC}
    try:
        rates = _tool_values(doc, "sph.rates", params) or {}
        L, U0 = float(case["L"]), float(case["U0"])
        nu = float(rates.get("nu", params.get("nu", 0.0)))
    except (KeyError, TypeError, ValueError):
        return out
    if ds is not None and "E_k" in ds and len(ds["t"]) > 1:
        t = float(ds["t"][-1])
        ek = ds["E_k"]
        exact = math.exp(-4 * nu * (2 * math.pi / L) ** 2 * t)
        if exact < 1:
            out["Ek_decay_error"] = abs(ek[-1] / ek[0] - exact) / (1 - exact)
    state = final_state(folder) if finished else None
    if state is not None:
        from ..cases.taylor_green import taylor_green_decay, taylor_green_velocity

        t_state = float(state.scalars.get("t", NAN))
        r, u = state.fields["r"].astype(float), state.fields["u"].astype(float)
        exact_u = taylor_green_velocity(r, L, U0, float(taylor_green_decay(t_state, L, nu)))
        out["u_L1_error"] = float(np.mean(np.abs(u - exact_u).sum(axis=1)) /
                                  np.mean(np.abs(exact_u).sum(axis=1)))
    return out


def final_state(folder: Path):
    """The state saved by the run's last checkpoint (written at the end), or None."""
    def load(path):
        from ..io.checkpoint import load_checkpoint

        return load_checkpoint(path)[0]

    return _read_optional(folder, "checkpoint.h5", load)


def velocity_error(state, reference) -> float:
    """Mean |u - u_ref| over particles matched by id, relative to the mean |u_ref|."""
    if state is None or reference is None or state.n != reference.n:
        return NAN
    a = state.fields["u"][np.argsort(state.fields["id"])].astype(float)
    b = reference.fields["u"][np.argsort(reference.fields["id"])].astype(float)
    return float(np.mean(np.linalg.norm(a - b, axis=1)) / np.mean(np.linalg.norm(b, axis=1)))
