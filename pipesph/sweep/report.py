"""``pipesph report DIR`` on a sweep folder: the sweep's figures (matplotlib, Agg).

* ``<sweep>_drift_vs_<axis>.png`` -- max |dE_total*|, max R_Dt* and max R_gradgamma* against
  each numeric axis (Co, M, ...), log-log, one line per value of the remaining axes (the
  paper's Figs. 5-8 style).
* ``<sweep>_cost_vs_error.png`` -- rate evaluations per unit t c0/L against the errors the
  sweep has (the energy drift; the velocity error against the reference run; the TGV's
  analytic errors), one line per value of the remaining axes.

Points that did not finish are marked at the value they reached (at the top edge without
one): diverged ones as crosses, failed or interrupted ones as open squares; pending ones are
counted in the title. Log axes say so in their label (:func:`log_axis`, also used by
:mod:`pipesph.report`).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..engine.errors import PipelineError

LABELS = {
    "courant": "Courant number Co = c0 dt / dx",
    "iterations": "inner iterations M",
    "tolerance": "relative inner tolerance",
    "nx": "resolution nx (particles across the width)",
    "h_over_dx": "h / dx",
    "relaxation": "relaxation factor f",
    "t_end": "end time t_end",
    "max_abs_dE_total_star": "max |E - E(0)| / E_k(0)",
    "max_R_dt_star": "max R_Dt L / (c0 E_k(0))",
    "max_R_gradgamma_star": "max R_gradgamma L / (c0 E_k(0))",
    "evals_per_unit_time": "rate evaluations per unit t c0 / L",
    "u_error": "velocity error against the reference",
    "Ek_decay_error": "E_k decay error against the analytic decay",
    "u_L1_error": "L1 velocity error against the analytic field",
    "wall_s": "wall time",
}
SHORT = {"courant": "Co", "iterations": "M", "tolerance": "tol"}
DRIFTS = ("max_abs_dE_total_star", "max_R_dt_star", "max_R_gradgamma_star")
ERRORS = ("max_abs_dE_total_star", "u_error", "Ek_decay_error", "u_L1_error")
PREFERRED = ("courant", "iterations", "tolerance", "nx")


def label(ds, name: str) -> str:
    """Quantity and unit for an axis label."""
    attrs = ds[name].attrs if name in ds.variables else {}
    text = LABELS.get(name) or attrs.get("long_name", name)
    units = attrs.get("units", "")
    if name in ds.variables and name in ds.coords and name not in LABELS and ":" in text:
        text = text.split(":", 1)[1].strip() or name
    shown = "-" if units in ("", "1") else units
    return f"{text} [{shown}]"


def _points(ds) -> list[dict]:
    """Every point as {coordinate: value, variable: value}."""
    dims = list(ds["status"].dims)
    shape = ds["status"].shape
    coords = {name: ds.coords[name] for name in ds.coords if ds.coords[name].dims and
              ds.coords[name].dims[0] in dims}
    rows = []
    for index in np.ndindex(*shape):
        where = dict(zip(dims, index))
        row = {"_index": index}
        for name, c in coords.items():
            v = c.values[where[c.dims[0]]]
            v = v.item() if hasattr(v, "item") else v
            row[name] = None if (isinstance(v, float) and math.isnan(v)) or v == "-" else v
        for name in ds.data_vars:
            if ds[name].dims == tuple(dims):
                v = ds[name].values[index]
                row[name] = v.item() if hasattr(v, "item") else v
        rows.append(row)
    return rows


def _numeric(values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _varying(ds) -> tuple[list[str], list[str]]:
    """(numeric, other) coordinates that take more than one value."""
    numeric, other = [], []
    for name in ds.coords:
        c = ds.coords[name]
        if not c.dims or c.dims[0] not in ds["status"].dims:
            continue
        vals = [v.item() if hasattr(v, "item") else v for v in c.values]
        distinct = {v for v in vals if not (isinstance(v, float) and math.isnan(v))}
        if len(distinct) < 2:
            continue
        (numeric if _numeric(vals) else other).append(name)
    numeric.sort(key=lambda n: (PREFERRED.index(n) if n in PREFERRED else len(PREFERRED), n))
    return numeric, other


def _line_keys(ds, x: str, numeric: list[str], other: list[str]) -> list[str]:
    """The coordinates that tell lines apart when plotting against ``x``: every other varying
    one, except those zipped with ``x`` (a ``[zip]`` group varies together) and the labels of
    a ``[[zip.NAME]]`` group (whose own coordinates say what differs)."""
    xdim = ds.coords[x].dims[0]
    zipped = xdim not in ds.coords  # a [zip] group: no index coordinate
    keys = []
    for name in numeric + other:
        if name in (x, xdim):
            continue
        dim = ds.coords[name].dims[0]
        if dim == xdim and zipped:
            continue
        if dim in ds.coords and dim != name and dim != xdim and dim in numeric + other:
            continue  # a coordinate of another labelled group: its label tells lines apart
        keys.append(name)
    return sorted(keys, key=lambda n: (n != "pipeline", n in numeric))


def _has_line(rows, x, keys) -> bool:
    """Some line has two points at different x."""
    for group in _groups(rows, keys).values():
        if len({r.get(x) for r in group if r["status"] in ("ok", *UNFINISHED)}) > 1:
            return True
    return False


def _fmt(name: str, value) -> str:
    if name == "pipeline":
        return Path(str(value).split(":")[-1]).stem
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _groups(rows, keys):
    groups: dict[tuple, list] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    return groups


def _title(ds) -> str:
    import json

    name = ds.attrs.get("title", "sweep").replace("pipesph sweep ", "")
    try:
        fixed = json.loads(ds.attrs.get("fixed", "{}"))
    except ValueError:
        fixed = {}
    shown = ", ".join(f"{k} = {v}" for k, v in fixed.items()
                      if k not in ("output_every", "checkpoint_every"))
    pipe = ds.attrs.get("pipeline", "")
    return f"sweep {name}" + (f": {pipe}" if pipe else "") + (f" ({shown})" if shown else "")


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


#: how points that did not finish are drawn (at the value they reached), and their legend
UNFINISHED = {
    "diverged": ({"marker": "x", "ms": 8, "mew": 2}, "diverged (at the value it reached)"),
    "failed": ({"marker": "s", "ms": 7, "mew": 1.5, "mfc": "none"},
               "failed or interrupted (at the value it reached)"),
}


def _plot_lines(ax, rows, x, y, keys, colours, markers=True, top=True):
    """One line per group (ok points, sorted by x); unfinished points marked as
    :data:`UNFINISHED` says, at the top edge when they have no value. Returns the statuses
    drawn."""
    drawn: set[str] = set()
    for i, (key, group) in enumerate(sorted(_groups(rows, keys).items(),
                                            key=lambda kv: tuple(map(str, kv[0])))):
        colour = colours[i % len(colours)]
        name = ", ".join(f"{SHORT.get(k, k)} {_fmt(k, v)}" if k != "pipeline" else _fmt(k, v)
                         for k, v in zip(keys, key) if v is not None) or None
        ok = sorted((r for r in group if r["status"] == "ok" and _positive(r.get(x))
                     and _positive(r.get(y))), key=lambda r: r[x])
        if ok:
            ax.plot([r[x] for r in ok], [r[y] for r in ok], "o-" if markers else "-",
                    color=colour, label=name, ms=4)
            drawn.add("ok")
        named = bool(ok)
        for status, (style, _) in UNFINISHED.items():
            bad = [r for r in group if r["status"] == status and _positive(r.get(x))]
            at_value = [r for r in bad if _positive(r.get(y))]
            at_top = [r for r in bad if not _positive(r.get(y))] if top else []
            if at_value:
                ax.plot([r[x] for r in at_value], [r[y] for r in at_value], ls="none",
                        color=colour, label=None if named else name, **style)
                named = True
                drawn.add(status)
            if at_top:  # stopped before a record with a value: at the top edge
                ax.plot([r[x] for r in at_top], [0.96] * len(at_top), ls="none",
                        color=colour, transform=ax.get_xaxis_transform(), clip_on=False,
                        label=None if named else name, **style)
                named = True
                drawn.add(status)
    return drawn


def make_sweep_report(folder: Path, out: Path) -> list[Path]:
    """Write the sweep figures of ``folder`` (holding ``sweep.nc``) into ``out``."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PipelineError("the report needs matplotlib: pip install 'pipesph[report]'") from None
    from .results import open_sweep

    folder, out = Path(folder), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = open_sweep(folder)
    rows = _points(ds)
    numeric, other = _varying(ds)
    prefix = folder.name
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    written: list[Path] = []
    title = _title(ds)
    left_out = {}
    for r in rows:
        if r["status"] not in ("ok", *UNFINISHED):
            left_out[r["status"]] = left_out.get(r["status"], 0) + 1
    note = (f" (not drawn: {', '.join(f'{n} {s}' for s, n in left_out.items())} of "
            f"{len(rows)} points)") if left_out else ""

    for x in numeric:
        keys = _line_keys(ds, x, numeric, other)
        if not _has_line(rows, x, keys):
            continue  # every value of x alone on its line: nothing to draw against it
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
        drawn: set[str] = set()
        for ax, y in zip(axes, DRIFTS):
            if y not in ds:
                ax.set_visible(False)
                continue
            drawn |= _plot_lines(ax, rows, x, y, keys, colours)
            ax.set_xlabel(label(ds, x))
            ax.set_ylabel(label(ds, y))
            _log_axes(ax, rows, x, y, discrete_x=True)
            ax.grid(alpha=0.3, which="both")
        if not drawn:
            plt.close(fig)
            continue
        _legend(axes[0], drawn)
        fig.suptitle(f"{title}{note}", fontsize=10)
        fig.tight_layout()
        written.append(_save(fig, out / f"{prefix}_drift_vs_{x}.png"))

    errors = [e for e in ERRORS if e in ds and np.isfinite(ds[e].values).any()]
    if "evals_per_unit_time" in ds and errors:
        axes_first = [n for n in numeric if n in ds.dims] + [n for n in numeric if n not in ds.dims]
        x_run = axes_first[0] if axes_first else None
        keys = _line_keys(ds, x_run, numeric, other) if x_run else list(other)
        fig, axes = plt.subplots(1, len(errors), figsize=(max(7.0, 5.2 * len(errors) + 0.6),
                                                          4.6), squeeze=False)
        drawn = set()
        for ax, y in zip(axes[0], errors):
            drawn |= _plot_lines(ax, rows, "evals_per_unit_time", y, keys, colours, top=False)
            if x_run and len(rows) <= 40:
                for r in rows:
                    if r["status"] == "ok" and _positive(r.get(y)) and \
                            _positive(r.get("evals_per_unit_time")):
                        ax.annotate(f"{SHORT.get(x_run, x_run)} {_fmt(x_run, r[x_run])}",
                                    (r["evals_per_unit_time"], r[y]),
                                    fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.set_xlabel(label(ds, "evals_per_unit_time"))
            ax.set_ylabel(label(ds, y))
            _log_axes(ax, rows, "evals_per_unit_time", y)
            ax.grid(alpha=0.3, which="both")
        _legend(axes[0][0], drawn)
        along = f", points labelled by {x_run}" if x_run else ""
        fig.suptitle(f"{title}\ncost against error{along}{note}", fontsize=10)
        fig.tight_layout()
        written.append(_save(fig, out / f"{prefix}_cost_vs_error.png"))
    if not written:
        raise PipelineError("nothing to draw: no finished point with a numeric axis or a "
                            "cost and an error", file=str(folder))
    return written


def _log_axes(ax, rows, x, y, discrete_x: bool = False) -> None:
    """Log scales where the values span more than a factor 3 (x) or 10 (y); a linear axis
    reads better below. ``discrete_x``: x holds the sweep's values (ticks at them)."""
    for name, axis, least in ((x, "x", 3), (y, "y", 10)):
        values = sorted({r.get(name) for r in rows if _positive(r.get(name))})
        if not values or values[-1] / values[0] <= least:
            continue
        ticks = values if axis == "x" and discrete_x and len(values) <= 8 else None
        log_axis(ax, axis, ticks)


def log_label(text: str) -> str:
    """An axis label marked as read on a log scale: ``quantity (log scale) [unit]``."""
    if "(log scale)" in text:
        return text
    head, sep, unit = text.rpartition(" [")
    if sep and unit.endswith("]"):
        return f"{head} (log scale) [{unit}"
    return f"{text} (log scale)".strip()


def _mantissa(value: float) -> float:
    return round(value / 10 ** math.floor(math.log10(value)), 6) if value > 0 else 0.0


def log_axis(ax, axis: str = "y", ticks=None) -> None:
    """Put ``axis`` ("x" or "y") of ``ax`` on a log scale: its label (set it first) says
    "(log scale)"; ticks at ``ticks`` (a sweep's values) if given, else by the range: two
    decades or more, 10^k only; one to two, plain numbers at 1, 2, 5 x 10^k; under one,
    plain numbers evenly spaced."""
    from matplotlib.ticker import (
        FixedLocator,
        FuncFormatter,
        LogFormatterSciNotation,
        LogLocator,
        MaxNLocator,
        NullFormatter,
        NullLocator,
    )

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_label_text(log_label(target.get_label_text()))
    plain = FuncFormatter(lambda v, _: f"{v:.4g}")
    lo, hi = ax.get_xlim() if axis == "x" else ax.get_ylim()
    decades = math.log10(hi / lo) if lo > 0 and hi > 0 else 10.0
    if ticks is not None or decades < 1:
        target.set_major_locator(FixedLocator(sorted(ticks)) if ticks is not None
                                 else MaxNLocator(nbins=6))
        target.set_major_formatter(plain)
        target.set_minor_locator(NullLocator())
        return
    target.set_major_locator(LogLocator(base=10, numticks=8))
    target.set_minor_locator(LogLocator(base=10, subs=np.arange(2, 10), numticks=12))
    if decades < 2:
        target.set_major_formatter(plain)
        target.set_minor_formatter(FuncFormatter(
            lambda v, _: f"{v:.4g}" if _mantissa(v) in (2.0, 5.0) else ""))
    else:
        target.set_major_formatter(LogFormatterSciNotation(base=10))
        target.set_minor_formatter(NullFormatter())


def _legend(ax, drawn=()) -> None:
    """The lines' legend, plus one black marker per kind of unfinished point drawn."""
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    for kind in (k for k in UNFINISHED if k in drawn):
        style, text = UNFINISHED[kind]
        handles.append(Line2D([], [], ls="none", color="k", **style))
        labels.append(text)
    if any(labels):
        ax.legend(handles, labels, fontsize=7)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
