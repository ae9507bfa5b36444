"""Paper Fig. 11 with particle shifting: the residues of the jets against N, read from a run
of the sweep file ``pipelines/sweeps/fig11_shifting.toml`` (issue 24, docs/residues.md).

    pipesph sweep pipesph:sweeps/fig11_shifting.toml --out runs/fig11
    python benchmarks/fig11_shifting.py runs/fig11 [--png docs/figures/residues/fig11_shifting.png]

Prints, per nx and per modifier set: N, the median of R_gradgamma* over t c0/L in
[``--from``, ``--to``] (default 2-6), their ratio off / on, the largest R_gradgamma* and
R_dt*, the closest pair over the run [dx] and max |dE_total*| (already relative to E_k(0):
the sweep's own summary). Times are read in t c0/L with c0 and L from each point's
resolved pipeline. The figure plots the median and the maximum of R_gradgamma* and R_dt* against N,
log-log, with and without shifting.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _label(modifiers: str) -> str:
    return "off" if modifiers in ("", "none") else "on"


def c0_over_l(point: Path) -> float:
    """c0 / L [s-1] from a sweep point's pipeline.resolved.toml (its [parameters])."""
    import tomllib

    with open(point / "pipeline.resolved.toml", "rb") as fh:
        par = tomllib.load(fh)["parameters"]
    return float(par["c0"]) / float(par["L"])


def rows(folder: Path, t_from: float, t_to: float) -> list[dict]:
    """One dict per sweep point: nx, modifiers, N and the figures of the module docstring."""
    from pipesph import open_sweep

    summary, series = open_sweep(folder, series=True)
    labels = {_label(str(m)) for m in summary["modifiers"].values}
    if labels != {"off", "on"} or summary.sizes["modifiers"] != 2:
        raise SystemExit(f"{folder}: expected the two modifier sets of fig11_shifting.toml "
                         f"(none, shifting), got {summary['modifiers'].values.tolist()}")
    out = []
    for nx in summary["nx"].values:
        for mod in summary["modifiers"].values:
            name = str(summary["point"].sel(nx=nx, modifiers=mod).values)
            if not name or str(summary["run_status"].sel(nx=nx, modifiers=mod).values) != "finished":
                print(f"skipped: nx {int(nx)}, {mod}: not finished in {folder}")
                continue
            tc = series["time"].values * c0_over_l(folder / "points" / name)
            window = (tc >= t_from) & (tc <= t_to)
            point = dict(nx=int(nx), modifiers=str(mod))
            s = series.sel(nx=nx, modifiers=mod)
            r_gg = s["R_gradgamma_star"].values
            r_dt = s["R_dt_star"].values
            point.update(
                N=int(nx) ** 2,
                median_R_gg=float(np.nanmedian(r_gg[window])),
                max_R_gg=float(np.nanmax(r_gg)),
                median_R_dt=float(np.nanmedian(r_dt[window])),
                max_R_dt=float(np.nanmax(r_dt)),
                closest=float(np.nanmin(s["min_pair_distance"].values)),
                max_dE=float(summary["max_abs_dE_total_star"].sel(nx=nx, modifiers=mod)),
                wall_s=float(summary["wall_s"].sel(nx=nx, modifiers=mod)),
            )
            out.append(point)
    return out


def table(points: list[dict]) -> str:
    head = ("| nx (N) | median R_gg* off | on | off / on | max R_gg* off / on | median R_dt* "
            "off / on | closest pair off / on [dx] | max \\|dE_total*\\| off / on "
            "| wall s off / on |")
    lines = [head, "|" + "---|" * 9]
    for nx in sorted({p["nx"] for p in points}):
        by = {_label(p["modifiers"]): p for p in points if p["nx"] == nx}
        if len(by) < 2:
            continue
        off, on = by["off"], by["on"]
        lines.append(
            f"| {nx} ({off['N']:,}) | {off['median_R_gg']:.3f} | {on['median_R_gg']:.3f} | "
            f"x{off['median_R_gg'] / on['median_R_gg']:.2f} | {off['max_R_gg']:.3f} / "
            f"{on['max_R_gg']:.3f} | {off['median_R_dt']:.2e} / {on['median_R_dt']:.2e} | "
            f"{off['closest']:.3f} / {on['closest']:.3f} | {off['max_dE']:.1e} / "
            f"{on['max_dE']:.1e} | {off['wall_s']:.0f} / {on['wall_s']:.0f} |")
    return "\n".join(lines)


def figure(points: list[dict], png: Path, t_from: float, t_to: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (key, name) in zip(axes, [("R_gg", "R_gradgamma*"), ("R_dt", "R_Dt*")]):
        for label, colour in (("off", "tab:red"), ("on", "tab:blue")):
            sel = sorted((p for p in points if _label(p["modifiers"]) == label),
                         key=lambda p: p["N"])
            n = [p["N"] for p in sel]
            ax.loglog(n, [p[f"median_{key}"] for p in sel], "o-", color=colour,
                      label=f"median, shifting {label}")
            ax.loglog(n, [p[f"max_{key}"] for p in sel], "s--", color=colour, mfc="none",
                      label=f"max, shifting {label}")
        ax.set_xticks(n, [f"{v:,}" for v in n])
        ax.tick_params(axis="x", which="minor", bottom=False, labelbottom=False)
        ax.set_xlabel("N (particles)")
        ax.set_ylabel(name)
        ax.set_title(f"{name} (median: t c0/L {t_from:g}-{t_to:g})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Jets, implicit midpoint (Anderson 1e-8) to t c0/L = 6: "
                 "pipelines/sweeps/fig11_shifting.toml")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    print(f"figure: {png}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="output folder of the fig11_shifting sweep")
    ap.add_argument("--from", dest="t_from", type=float, default=2.0, help="window start, t c0/L")
    ap.add_argument("--to", dest="t_to", type=float, default=6.0, help="window end, t c0/L")
    ap.add_argument("--png", type=Path, help="write the figure here")
    args = ap.parse_args(argv)
    points = rows(args.folder, args.t_from, args.t_to)
    print(table(points))
    if args.png:
        figure(points, args.png, args.t_from, args.t_to)
    return 0


if __name__ == "__main__":
    sys.exit(main())
