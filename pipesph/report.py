"""``pipesph report``: the paper's figures from one or more run directories (matplotlib).

Runs are grouped by case (the case tool of each run's ``pipeline.resolved.toml``: the jets,
the Taylor-Green vortex, ...); each case gets its own figures, on its own dimensionless
time axis (t c0/L for the jets, t U0/L for the Taylor-Green vortex, t in s otherwise). With
runs of one case the files are named as below; with several, ``<name>_<case>.png``.

* ``energy.png`` -- relative change of the total energy, signed and as |dE*| on a log
  axis, and of the kinetic energy (Figs. 2, 6, 9)
* ``residuals.png`` -- |R_Dt*| and |R_gradgamma*| (Figs. 5, 7, 10)
* ``tgv_decay.png`` -- Taylor-Green kinetic energy against the analytic decay, and the
  difference (Fig. 14); the extruded 3-D vortex too
* ``tgv3d_dissipation.png`` -- the 3-D Taylor-Green vortex: E_k and E_c per unit volume,
  -dE_k/dt (over 0.1 L/V0) and the viscous dissipation -P_mu, with the DNS peak
* ``snapshot_<run>.png`` -- a strip of snapshots (``times``, default four from the first to
  the last) coloured by the pressure and by e_gradgamma (Figs. 3, 4, 12); in 3-D the
  particles of one slice (within dx/2 of the lattice plane nearest the middle in z), not a
  projection, as the figure's title says

Every line is labelled with its run: the pipeline's name, its modifiers and the parameters
set on the command line (``heun, Co = 0.1``); settings shared by every run of a figure go
to its title instead. A run that did not finish (its ``run.json`` says interrupted, diverged,
failed or running) is drawn dashed, its label saying where it stopped
(``heun (interrupted at t c0 / L = 0.6)``). Log axes say "(log scale)" in their label; the
snapshots of a strip share one colour range (and one colour bar) per quantity.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .engine.errors import PipelineError
from .sweep.report import log_axis

#: how a case makes time dimensionless: (velocity parameter, length parameter, axis label)
CASE_TIME = {
    "case.jets": ("c0", "L", "t c0 / L [-]"),
    "case.taylor_green": ("U0", "L", "t U0 / L [-]"),
    "case.taylor_green_3d": ("V0", "L", "t V0 / L [-]"),
}
#: short names of cases, for titles and file names
CASE_NAMES = {"case.jets": "jets", "case.taylor_green": "tgv", "case.taylor_green_3d": "tgv3d"}
CASE_TITLES = {"case.jets": "jets impact", "case.taylor_green": "Taylor-Green vortex",
               "case.taylor_green_3d": "3-D Taylor-Green vortex"}
#: the reference DNS of the 3-D Taylor-Green vortex at Re 1600 (the 512^3 pseudo-spectral
#: run of the 2nd International Workshop on High-Order CFD Methods, case C3.5; van Rees et
#: al. 2011): the peak of -dE_k/dt per unit volume, rho0 V0^3 / L, and its time, L / V0
TGV3D_DNS_PEAK = (0.01286, 9.0)
#: short labels of parameters in legends (as in the sweep figures)
SHORT = {"courant": "Co", "iterations": "M", "tolerance": "tol", "h_over_dx": "h/dx"}
#: parameters that say how long or how often to write, not what was computed: not in labels
NOT_IN_LABELS = ("t_end", "output_every", "checkpoint_every", "checkpoint_seconds")
#: modifiers that only add output files: not in labels
OUTPUT_MODIFIERS = ("paraview",)
#: percentiles of the colour range of e_gradgamma (its extremes sit on a few particles)
ROBUST_PERCENTILES = (2.0, 98.0)
#: run.json statuses of a run that did not reach t_end, as its label says them
UNFINISHED = {"interrupted": "interrupted", "diverged": "diverged", "failed": "failed",
              "running": "running or killed"}


@dataclass
class Run:
    path: Path
    series: object                 # xarray Dataset of series.nc
    params: dict
    name: str
    case_tool: str
    overrides: dict = field(default_factory=dict)
    modifiers: list = field(default_factory=list)
    label: str = ""
    status: str = ""               # run.json's status ("" without one)
    t_stop: float | None = None    # time reached [s] of a run that did not finish

    @property
    def case(self) -> str:
        short = self.case_tool.removeprefix("case.").replace(".", "_")
        return CASE_NAMES.get(self.case_tool, short or "run")

    def time_scale(self) -> float:
        """Factor from t [s] to the case's dimensionless time (1 for an unknown case)."""
        spec = CASE_TIME.get(self.case_tool)
        if spec is None:
            return 1.0
        speed, length = spec[:2]
        return float(self.params.get(speed, 1.0)) / float(self.params.get(length, 1.0))

    def time_label(self) -> str:
        spec = CASE_TIME.get(self.case_tool)
        return spec[2] if spec else "t [s]"

    def time_symbol(self) -> str:
        return self.time_label().removesuffix(" [-]").removesuffix(" [s]")

    def scaled_time(self):
        return self.series["time"].values * self.time_scale()

    @property
    def finished(self) -> bool:
        return self.status not in UNFINISHED

    def stop_note(self) -> str:
        """``(interrupted at t c0 / L = 0.6)`` for a run that did not finish, else ''."""
        if self.finished:
            return ""
        at = f" at {self.time_symbol()} = {self.t_stop * self.time_scale():.3g}" \
            if self.t_stop is not None else ""
        return f"({UNFINISHED[self.status]}{at})"

    def style(self) -> dict:
        """Line style: dashed for a run that did not finish."""
        return {} if self.finished else {"ls": "--"}


def _format_value(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def setting_text(name: str, value) -> str:
    """One override as a legend shows it: ``Co = 0.1``, ``anderson``, ``M = 30``."""
    if name == "solver" and isinstance(value, str):
        return value
    return f"{SHORT.get(name, name)} = {_format_value(value)}"


def _module_name(ref: str) -> str:
    return Path(str(ref).split(":")[-1]).stem


def run_label(name: str, overrides: dict, modifiers=(), leave_out=()) -> str:
    """The pipeline's name, ``+ modifier`` for each modifier (but those that only add
    outputs) and its overrides (but those of :data:`NOT_IN_LABELS`)."""
    parts = [name + "".join(f" + {_module_name(m)}" for m in modifiers
                            if _module_name(m) not in OUTPUT_MODIFIERS)]
    parts += [setting_text(k, v) for k, v in overrides.items()
              if k not in NOT_IN_LABELS and k not in leave_out]
    return ", ".join(parts)


def _case_tool(doc: dict) -> str:
    """The tool of the resolved pipeline's block ``case`` (``case.jets``, a plugin's
    ``shear.wave``, ...), else a top-level ``case.*`` tool, else ''."""
    for entry in doc.get("blocks", {}).get("case", []):
        if isinstance(entry, dict) and entry.get("tool"):
            return str(entry["tool"])
    for entry in doc.get("tools", []):
        if isinstance(entry, dict) and str(entry.get("tool", "")).startswith("case."):
            return entry["tool"]
    return ""


def load_run(run_dir) -> Run:
    """A run directory's series, parameters, case and label."""
    import xarray as xr

    from .engine.loader import parameter_values

    run_dir = Path(run_dir)
    series = run_dir / "series.nc"
    if not series.exists():
        raise PipelineError("not a run directory (no series.nc)", file=str(run_dir))
    resolved = run_dir / "pipeline.resolved.toml"
    doc = tomllib.loads(resolved.read_text()) if resolved.exists() else {}
    values = parameter_values({"parameters": doc.get("parameters", {}),
                               "sources": [str(resolved)]})
    with xr.open_dataset(series) as ds:
        ds = ds.load()
    if "time" not in ds.coords:
        raise PipelineError("series.nc has no coordinate 'time' (written by pipesph < 0.2, "
                            "whose coordinate was 't'; rename it: ds.rename(t='time'))",
                            file=str(series))
    prov = doc.get("provenance", {})
    name = doc.get("pipeline", {}).get("name") or run_dir.name
    status, t_stop = _run_status(run_dir, ds)
    return Run(path=run_dir, series=ds, params=values, name=name, case_tool=_case_tool(doc),
               overrides=dict(prov.get("overrides", {})),
               modifiers=list(prov.get("modifiers", [])), status=status, t_stop=t_stop)


def _run_status(run_dir: Path, series) -> tuple[str, float | None]:
    """``run.json``'s status and, for a run that did not finish, the time it reached (from
    run.json, else the last record)."""
    from .api import read_summary

    summary = read_summary(run_dir) or {}
    status = summary.get("status") if isinstance(summary.get("status"), str) else ""
    if status not in UNFINISHED:
        return status, None
    times = series["time"].values
    t = summary.get("t") if status != "running" else None  # a killed run's t is stale
    if not isinstance(t, (int, float)) or not np.isfinite(t):
        t = float(times[-1]) if len(times) else None
    return status, t


def _label_runs(runs: list[Run]) -> str:
    """Set each run's label; returns the settings all runs share (for the title)."""
    shared = {}
    if len(runs) > 1:
        first = runs[0].overrides
        shared = {k: v for k, v in first.items() if k not in NOT_IN_LABELS
                  and all(k in r.overrides and r.overrides[k] == v for r in runs[1:])}
    # a setting some runs override and others leave at its default: name the default too
    varied = [k for r in runs for k in r.overrides if k not in shared and k not in NOT_IN_LABELS]
    for r in runs:
        settings = dict(r.overrides)
        for k in dict.fromkeys(varied):
            if k not in settings and k in r.params:
                settings[k] = r.params[k]
        r.label = run_label(r.name, settings, r.modifiers, leave_out=shared)
    names = [r.label for r in runs]
    for r in runs:  # two runs that still read the same: add the folder
        if names.count(r.label) > 1:
            r.label += f" ({r.path.name})"
        if not r.finished:
            r.label += f" {r.stop_note()}"
    return ", ".join(setting_text(k, v) for k, v in shared.items())


def make_report(run_dirs, out_dir, times=None) -> list[Path]:
    """Write the figures for ``run_dirs`` into ``out_dir``; returns the files written.

    ``times``: the snapshot times of the strips, in each case's time unit (t c0/L for the
    jets, t U0/L for the Taylor-Green vortex, s otherwise); the nearest snapshot is shown.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PipelineError("the report needs matplotlib: pip install 'pipesph[report]'") from None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sweeps = [Path(d) for d in run_dirs if (Path(d) / "sweep.nc").exists()]
    written = []
    if sweeps:  # a sweep folder gets the sweep figures
        from .sweep.report import make_sweep_report

        for folder in sweeps:
            written += make_sweep_report(folder, out)
        run_dirs = [d for d in run_dirs if Path(d) not in sweeps]
        if not run_dirs:
            return written
    runs = [load_run(d) for d in run_dirs]
    cases: dict[str, list[Run]] = {}
    for r in runs:
        cases.setdefault(r.case, []).append(r)
    for case, group in cases.items():
        suffix = f"_{case}" if len(cases) > 1 else ""
        shared = _label_runs(group)
        title = CASE_TITLES.get(group[0].case_tool, case)
        context = f"{title}" + (f" ({shared})" if shared else "")
        written.append(_energy_figure(plt, group, context, out / f"energy{suffix}.png"))
        if any(n in r.series for r in group for n in ("R_dt_star", "R_gradgamma_star")):
            written.append(_residual_figure(plt, group, context, out / f"residuals{suffix}.png"))
        if any("min_pair_distance" in r.series for r in group):
            written.append(_spacing_figure(plt, group, context, out / f"spacing{suffix}.png"))
        viscous = [r for r in group if float(r.params.get("nu", 0.0)) > 0 and "E_k" in r.series
                   and r.case_tool == "case.taylor_green"]
        if viscous:
            written.append(_decay_figure(plt, viscous, context, out / f"tgv_decay{suffix}.png"))
        brachet = [r for r in group if r.case_tool == "case.taylor_green_3d" and "E_k" in r.series]
        if brachet:
            written.append(_dissipation_figure(plt, brachet, context,
                                               out / f"tgv3d_dissipation{suffix}.png"))
    for r in runs:
        snap = r.path / "particles.nc"
        if snap.exists():
            written.append(_snapshot_strip(plt, r, snap, out / f"snapshot_{r.path.name}.png",
                                           times))
    return written


# ---------------------------------------------------------------------------- helpers


def _positive(values) -> np.ndarray:
    """|values| with zeros (exact conservation, the initial record) masked for a log axis."""
    v = np.abs(np.asarray(values, dtype=float))
    return np.where(v > 0, v, np.nan)


def _unit(ds, name) -> str:
    units = str(ds[name].attrs.get("units", "")) if name in ds.variables else ""
    return "-" if units in ("", "1") else units


def _legend(ax, n) -> None:
    if n:
        ax.legend(fontsize=8, loc="best", framealpha=0.85)


def _energy_figure(plt, runs, context, target) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(15.5, 4.4))
    shown = 0
    for r in runs:
        x, ds = r.scaled_time(), r.series
        if "dE_total_star" in ds:
            axes[0].plot(x, ds["dE_total_star"].values, label=r.label, **r.style())
            axes[1].plot(x, _positive(ds["dE_total_star"].values), label=r.label, **r.style())
            shown += 1
        if "dE_k_star" in ds:
            axes[2].plot(x, ds["dE_k_star"].values, label=r.label, **r.style())
    time_label = runs[0].time_label()
    axes[0].set_ylabel("(E - E(0)) / E_k(0) [-]")
    axes[0].set_title("total energy (Eq. 60), signed")
    axes[0].axhline(0.0, color="0.5", lw=0.6)
    axes[1].set_ylabel("|E - E(0)| / E_k(0) [-]")
    axes[1].set_title("total energy (Eq. 60), magnitude")
    axes[2].set_ylabel("(E_k - E_k(0)) / E_k(0) [-]")
    axes[2].set_title("kinetic energy (Eq. 60)")
    for ax in axes:
        ax.set_xlabel(time_label)
        ax.grid(alpha=0.35, which="major")
        ax.grid(alpha=0.12, which="minor")
    if shown:
        log_axis(axes[1])
    _legend(axes[0], shown)
    fig.suptitle(f"{context}: change of the total energy E = E_k + E_p + E_c (+ E_mu) and "
                 "of the kinetic energy", fontsize=11)
    return _save(fig, target)


def _residual_figure(plt, runs, context, target) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharex=True)
    names = (("R_dt_star", "time-integration residual |R_Dt| L / (c0 E_k(0)) [-]",
              "R_Dt* (Eq. 61): time integration"),
             ("R_gradgamma_star", "|R_gradgamma| L / (c0 E_k(0)) [-]",
              "R_gradgamma* (Eq. 61): free surface, disorder"))
    drawn = [0, 0]
    for r in runs:
        x = r.scaled_time()
        for k, (name, _, _) in enumerate(names):
            if name in r.series:
                axes[k].plot(x, _positive(r.series[name].values), label=r.label, **r.style())
                drawn[k] += 1
    for k, (ax, (_, ylabel, title)) in enumerate(zip(axes, names)):
        ax.set_xlabel(runs[0].time_label())
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.35, which="major")
        ax.grid(alpha=0.12, which="minor")
        if drawn[k]:
            log_axis(ax)
    _legend(axes[0], drawn[0])
    fig.suptitle(f"{context}: energy residuals", fontsize=11)
    return _save(fig, target)


def _spacing_figure(plt, runs, context, target) -> Path:
    """The smallest pair distance over dx against time: clumping as one curve per run."""
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    drawn = 0
    for r in runs:
        if "min_pair_distance" in r.series:
            ax.plot(r.scaled_time(), r.series["min_pair_distance"].values, label=r.label,
                    **r.style())
            drawn += 1
    for level, text in ((0.5, "0.5 dx"), (0.3, "0.3 dx")):
        ax.axhline(level, color="0.55", lw=0.7, ls=":")
        ax.annotate(text, (0.0, level), xycoords=("axes fraction", "data"), fontsize=7,
                    color="0.4", va="bottom")
    ax.set_ylim(0.0, max(1.05, ax.get_ylim()[1]))
    ax.set_xlabel(runs[0].time_label())
    ax.set_ylabel("min pair distance / dx [-]")
    ax.set_title("particle distribution: the closest pair")
    ax.grid(alpha=0.35)
    _legend(ax, drawn)
    fig.suptitle(f"{context}: smallest distance between two particles", fontsize=11)
    return _save(fig, target)


def _decay_figure(plt, runs, context, target) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharex=True)
    first = runs[0]
    for r in runs:
        t = r.series["time"].values
        ek = r.series["E_k"].values
        k = 2 * np.pi / float(r.params["L"])
        exact = np.exp(-4 * float(r.params["nu"]) * k * k * t)
        axes[0].plot(r.scaled_time(), ek / ek[0], label=r.label, **r.style())
        axes[1].plot(r.scaled_time(), ek / ek[0] - exact, label=r.label, **r.style())
    t = first.series["time"].values
    k = 2 * np.pi / float(first.params["L"])
    axes[0].plot(first.scaled_time(), np.exp(-4 * float(first.params["nu"]) * k * k * t),
                 "k--", lw=1.2, label="analytic exp(-4 nu k^2 t)")
    axes[0].set_ylabel("kinetic energy E_k / E_k(0) [-]")
    axes[0].set_title("kinetic energy decay")
    log_axis(axes[0])
    axes[1].set_ylabel("E_k / E_k(0) - exp(-4 nu k^2 t) [-]")
    axes[1].set_title("difference from the analytic decay")
    axes[1].axhline(0.0, color="0.5", lw=0.6)
    for ax in axes:
        ax.set_xlabel(first.time_label())
        ax.grid(alpha=0.35, which="major")
        ax.grid(alpha=0.12, which="minor")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{context}: kinetic energy against the analytic decay", fontsize=11)
    return _save(fig, target)


#: spacing of the records -dE_k/dt is differenced over, in L / V0 (the reference DNS series
#: is sampled every 0.1 L / V0; step-to-step differences are dominated by acoustic noise)
TGV3D_RATE_SPACING = 0.1


def tgv3d_dissipation(run: Run):
    """(t V0/L, E_k and E_c / (rho0 V0^2 |Omega|), mid-times, -dE_k/dt, -P_mu) of a 3-D
    Taylor-Green run, per unit volume (rates in rho0 V0^3 / L). -dE_k/dt by central
    differences of series.nc's E_k between records about ``TGV3D_RATE_SPACING`` apart, at
    their mid-times; -P_mu (the SPH viscous term's dissipation at t*, NaN without the
    analysis) at every record."""
    p = run.params
    L, V0, rho0 = float(p.get("L", 1.0)), float(p.get("V0", 1.0)), float(p.get("rho0", 1.0))
    volume = (2 * np.pi * L) ** 3
    scale = rho0 * V0**2 * volume
    t = run.series["time"].values * V0 / L
    ek = run.series["E_k"].values / scale
    ec = run.series["E_c"].values / scale if "E_c" in run.series else np.full(t.shape, np.nan)
    grid = np.arange(t[0], t[-1] + 1e-12, TGV3D_RATE_SPACING) if len(t) else t
    picks = np.unique(np.searchsorted(t, grid).clip(0, max(len(t) - 1, 0)))
    tp, ep = t[picks], ek[picks]
    rate = -np.diff(ep) / np.diff(tp)
    mu = (-run.series["P_mu"].values * L / (rho0 * V0**3 * volume)
          if "P_mu" in run.series else np.full(t.shape, np.nan))
    return t, ek, ec, 0.5 * (tp[1:] + tp[:-1]), rate, mu


def _dissipation_figure(plt, runs, context, target) -> Path:
    """3-D Taylor-Green: E_k (and E_c, where the analysis books it) and the decay rate
    -dE_k/dt beside the SPH viscous dissipation -P_mu (their difference is what the scheme
    loses otherwise: numerical dissipation, or exchange with E_c), with the DNS peak."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharex=True)
    peak, t_peak = TGV3D_DNS_PEAK
    top = 2.0 * peak
    for r in runs:
        t, ek, ec, tm, rate, mu = tgv3d_dissipation(r)
        line = axes[0].plot(t, ek, label=f"{r.label}: E_k", **r.style())[0]
        if np.isfinite(ec).any():
            axes[0].plot(t, ec, color=line.get_color(), ls=":", label=f"{r.label}: E_c")
        axes[1].plot(tm, rate, color=line.get_color(), label=f"{r.label}: -dE_k/dt", **r.style())
        if np.isfinite(mu[1:]).any():
            axes[1].plot(t[1:], mu[1:], color=line.get_color(), ls=":",
                         label=f"{r.label}: viscous -P_mu")
        if len(rate):
            top = max(top, 1.2 * float(np.nanpercentile(rate, 98)))
    axes[1].plot([t_peak], [peak], "k*", ms=10, label=f"DNS peak {peak:g} at t = {t_peak:g}")
    axes[1].set_ylim(-0.25 * top, top)
    axes[0].set_ylabel("energy / (rho0 V0^2 |Omega|) [-]")
    axes[0].set_title("kinetic (solid) and compressibility (dotted) energy per unit volume")
    axes[1].set_ylabel("dissipation rate L / (rho0 V0^3 |Omega|) [-]")
    axes[1].set_title(f"-dE_k/dt (solid, over {TGV3D_RATE_SPACING:g} L/V0) and the viscous "
                      "term's -P_mu (dotted)", fontsize=10)
    for ax in axes:
        ax.set_xlabel(runs[0].time_label())
        ax.grid(alpha=0.35)
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{context}: kinetic energy and dissipation (Re = V0 L / nu)", fontsize=11)
    return _save(fig, target)


def _pick_times(available: np.ndarray, wanted, count: int = 4) -> list[int]:
    """Indices of the snapshots nearest to *wanted* (default: *count* evenly spaced)."""
    if not len(available):
        return []
    if wanted:
        picks = [int(np.argmin(np.abs(available - w))) for w in wanted]
    else:
        picks = np.unique(np.linspace(0, len(available) - 1, min(count, len(available)))
                          .round().astype(int)).tolist()
    return list(dict.fromkeys(picks))   # in order, each once


def _colour_range(name: str, values: np.ndarray) -> tuple[float, float, str]:
    """(vmin, vmax, colour map) of one quantity over every snapshot of a strip."""
    finite = values[np.isfinite(values)]
    if name == "e_gradgamma":   # symmetric, from robust percentiles
        lo, hi = np.percentile(finite, ROBUST_PERCENTILES) if finite.size else (0.0, 0.0)
        bound = float(max(abs(lo), abs(hi))) or 1.0
        return -bound, bound, "coolwarm"
    lo, hi = np.percentile(finite, (0.5, 99.5)) if finite.size else (0.0, 1.0)
    return float(lo), float(hi if hi > lo else lo + 1.0), "viridis"


def _snapshot_strip(plt, run: Run, path: Path, target: Path, times=None) -> Path:
    """One row per quantity, one column per snapshot; each row one colour range (over all
    its snapshots) and one colour bar."""
    import xarray as xr
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    with xr.open_dataset(path) as ds:
        scaled = ds["time"].values * run.time_scale()
        picks = _pick_times(scaled, times)
        snaps = ds.isel(time=picks).load()
    rows = [name for name in ("p", "e_gradgamma") if name in snaps]
    ncol = max(1, len(picks))
    fig, axes = plt.subplots(max(1, len(rows)), ncol, figsize=(3.3 * ncol + 1.2,
                                                                3.2 * max(1, len(rows)) + 0.6),
                             squeeze=False, sharex=True, sharey=True)
    x_all, y_all = snaps["x"].values, snaps["y"].values
    keep, where = _slice_3d(snaps)
    n = int(keep[0].sum()) if keep is not None else x_all.shape[1]
    size = float(np.clip(9000.0 / n, 0.3, 12.0))
    for i, name in enumerate(rows):
        values = snaps[name].values
        if keep is not None:  # 3-D: the colour range of what the slice shows
            values = np.where(keep, values, np.nan)
        vmin, vmax, cmap = _colour_range(name, values)
        norm = Normalize(vmin, vmax)   # one object: every panel of the row the same range
        for j in range(len(picks)):
            ax = axes[i, j]
            sel = keep[j] if keep is not None else slice(None)
            ax.scatter(x_all[j][sel], y_all[j][sel], c=values[j][sel], s=size, linewidths=0,
                       norm=norm, cmap=cmap)
            ax.set_aspect("equal")
            ax.set_title(f"{run.time_symbol()} = {scaled[picks[j]]:.3g}", fontsize=10)
            if i == len(rows) - 1:
                ax.set_xlabel(f"x [{_unit(snaps, 'x')}]")
            if j == 0:
                ax.set_ylabel(f"y [{_unit(snaps, 'y')}]")
        with np.errstate(invalid="ignore"):
            below, above = bool((values < vmin).any()), bool((values > vmax).any())
        extend = {(True, True): "both", (True, False): "min", (False, True): "max"}.get(
            (below, above), "neither")
        quantity = "pressure p" if name == "p" else name
        fig.colorbar(ScalarMappable(norm, cmap), ax=list(axes[i, :]), extend=extend,
                     label=f"{quantity} [{_unit(snaps, name)}]", shrink=0.9, pad=0.02)
    note = (f"\ne_gradgamma: colour range from its percentiles {ROBUST_PERCENTILES[0]:g} and "
            f"{ROBUST_PERCENTILES[1]:g} (symmetric; arrows: values beyond it)"
            if "e_gradgamma" in rows else "")
    label = " ".join(filter(None, [run_label(run.name, run.overrides, run.modifiers),
                                   run.stop_note()]))
    fig.suptitle(f"{label}  (run folder {run.path.name}){where}{note}", fontsize=10)
    return _save(fig, target, tight=False)


def _slice_3d(snaps):
    """3-D snapshots are drawn as a slice, not a projection: the particles within half a
    spacing of the plane z = z0 (the lattice plane nearest the middle of the first
    snapshot's z range; the spacing (m / rho)^(1/3)). Returns (mask (time, particle), the
    title's note), or (None, '') in 2-D."""
    if "z" not in snaps:
        return None, ""
    z = snaps["z"].values
    spacing = float(np.nanmedian(np.cbrt(snaps["m"].values[0] / snaps["rho"].values[0]))) \
        if "m" in snaps and "rho" in snaps else float(np.nanmax(z[0]) - np.nanmin(z[0])) / 10
    mid = 0.5 * (np.nanmin(z[0]) + np.nanmax(z[0]))
    z0 = float(z[0][np.nanargmin(np.abs(z[0] - mid))])
    keep = np.abs(z - z0) <= 0.5 * spacing
    return keep, (f"\n3-D: slice |z - z0| <= dx/2 at z0 = {z0:.4g} {_unit(snaps, 'z')} "
                  f"(dx = {spacing:.3g}), not a projection")


def _save(fig, path: Path, tight: bool = True) -> Path:
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight" if not tight else None)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
