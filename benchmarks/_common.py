"""Shared helpers of the benchmark scripts: run a pipeline quietly and collect figures."""
from __future__ import annotations

import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PIPELINES = ROOT / "pipelines"


def run_case(pipeline: str, overrides: dict, keep: Path | None = None, modifiers=()):
    """Run ``pipelines/<pipeline>.toml`` (or a ``MODULE:PATH`` reference) with overrides and
    modifiers; returns (result or None, series dataset or None, wall seconds, failure message
    or None). A blow-up is a result: its message comes back, and the series written so far.
    """
    import xarray as xr

    from pipesph.api import run

    out = keep or Path(tempfile.mkdtemp(prefix="pipesph-bench-"))
    path = pipeline if ":" in pipeline else PIPELINES / f"{pipeline}.toml"
    start = time.perf_counter()
    try:
        result = run(path, overrides, out_dir=out, quiet=True, modifiers=modifiers)
        failure = None
    except Exception as exc:  # noqa: BLE001 - a blow-up is a result here
        result, failure = None, f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
    wall = time.perf_counter() - start
    series = None
    if (out / "series.nc").exists():
        with xr.open_dataset(out / "series.nc") as ds:
            series = ds.load()
    return result, series, wall, failure


def cpu_step_time(pipeline: str, overrides: dict, steps: int):
    """(CPU seconds per step, the longer run's result): the difference of a 5-step run and
    a (5 + ``steps``)-step run of this process, so set-up and compilation cancel; with one
    numba thread the CPU time is the run's own work, whatever else shares the machine."""
    base = {**overrides, "output_every": 10**6}
    timed = []
    for n in (5, 5 + steps):
        start = time.process_time()
        result, _s, _wall, fail = run_case(pipeline, {**base, "steps": n})
        if fail:
            raise SystemExit(f"{pipeline}: {fail}")
        timed.append(time.process_time() - start)
    return (timed[1] - timed[0]) / steps, result


def set_overrides(parser, items: list[str]) -> dict:
    """``--set NAME=VALUE`` items as ``pipesph run --set`` reads them (TOML, else a string);
    a malformed item is a usage error of ``parser``."""
    from pipesph.engine.errors import PipelineError
    from pipesph.engine.pipeline_parameters import parse_override

    try:
        return dict(parse_override(item) for item in items)
    except PipelineError as exc:
        parser.error(str(exc))


def value_at(series, name: str, t: float) -> float:
    """``series[name]`` at the record nearest to time t (NaN if absent)."""
    if series is None or name not in series or series.sizes.get("time", 0) == 0:
        return float("nan")
    k = int(np.argmin(np.abs(series["time"].values - t)))
    if abs(series["time"].values[k] - t) > 0.51 * float(series["dt"].values[-1]):
        return float("nan")
    return float(series[name].values[k])


def max_abs(series, name: str) -> float:
    if series is None or name not in series:
        return float("nan")
    v = np.abs(series[name].values)
    return float(np.nanmax(v)) if np.isfinite(v).any() else float("nan")


def print_table(rows: list[dict], columns: list[tuple[str, str]], csv_path: str | None = None):
    """Print rows as an aligned table (columns: (key, format)); optionally also as CSV."""
    header = [key for key, _ in columns]
    widths = [max(len(key), 10) for key in header]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    for row in rows:
        cells = []
        for (key, fmt), w in zip(columns, widths):
            value = row.get(key, "")
            cells.append((format(value, fmt) if isinstance(value, (int, float)) and fmt else
                          str(value)).rjust(w))
        print("  ".join(cells))
    sys.stdout.flush()
    if csv_path:
        with open(csv_path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)


def velocity_error(state, reference) -> float:
    """Mean |u - u_ref| over particles, matched by id, relative to the mean |u_ref|."""
    if state is None or reference is None:
        return float("nan")
    a = state.fields["u"][np.argsort(state.fields["id"])]
    b = reference.fields["u"][np.argsort(reference.fields["id"])]
    return float(np.mean(np.linalg.norm(a - b, axis=1)) / np.mean(np.linalg.norm(b, axis=1)))
