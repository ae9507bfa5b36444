"""The jets' free-surface residue against the energy that delta-SPH dissipates, with and
without particle shifting (issue 24: delta+-SPH, Sun et al. 2017, is the shift of
``pipesph_shifting:shifting.toml`` together with the density diffusion of
``pipesph_deltasph:deltasph.toml``).

For each scheme and each diffusion coefficient delta (0: no diffusion) runs the jets (nx 60
by default, to t c0/L = 6) plain and with the shifting modifier's defaults, and reads the
series: the median R_gradgamma* over t c0/L in [2, 6], its ratio to the plain run without
diffusion ("x plain"), the energy the diffusion took out, -int P_delta dt / E_k(0), what the
books leave unexplained, max |E_total - E_total(0) - int P_delta dt| / E_k(0), and the
closest pair over the run [dx].

    python benchmarks/residue_vs_delta.py                                 # Heun and midpoint
    python benchmarks/residue_vs_delta.py --schemes heun --delta 0 0.005 0.01
    python benchmarks/residue_vs_delta.py --png docs/figures/residues/residue_vs_delta.png
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _common import print_table, run_case
from residue_split import SCHEMES, SHIFTING  # the same runs as the residue split's

DELTASPH = "pipesph_deltasph:deltasph.toml"
SCALE = 100.0  # t c0/L of the jets (c0 = 100 m/s, L = 1 m)


def figures_of(series, window) -> dict:
    """Median R_gradgamma* over ``window`` (t c0/L), the diffusion's energy, the books'
    remainder (both / E_k(0)) and the closest pair [dx] of one run's series."""
    t = series["time"].values * SCALE
    inside = (t >= window[0]) & (t <= window[1])
    ek0 = float(series["E_k"].values[0])
    e_total = series["E_total"].values
    if "P_delta" in series:
        # P_delta is booked at the step's analysed state, like every power of the balance
        diffused = np.cumsum(np.nan_to_num(series["P_delta"].values) * series["dt"].values)
    else:
        diffused = np.zeros_like(e_total)
    return {"median_R*": float(np.nanmedian(series["R_gradgamma_star"].values[inside])),
            "dissipated/Ek0": float(-diffused[-1] / ek0) + 0.0,  # no -0.0 in the table
            "unbooked/Ek0": float(np.nanmax(np.abs(e_total - e_total[0] - diffused)) / ek0),
            "closest_pair": float(np.nanmin(series["min_pair_distance"].values)),
            "t_end": float(t[-1])}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=60)
    ap.add_argument("--t-end", type=float, default=6.0, help="t c0/L")
    ap.add_argument("--schemes", nargs="+", default=["heun", "midpoint"], choices=list(SCHEMES))
    ap.add_argument("--delta", nargs="+", type=float,
                    default=[0.0, 0.003, 0.005, 0.01, 0.03, 0.1])
    ap.add_argument("--window", nargs=2, type=float, default=[2.0, 6.0], help="t c0/L")
    ap.add_argument("--keep", default=None, help="folder for the runs (default: a temp dir)")
    ap.add_argument("--csv", default=None)
    ap.add_argument("--png", default=None, help="the figure: R* against the energy dissipated")
    args = ap.parse_args()
    keep = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="pipesph-delta-"))
    base = {"nx": args.nx, "t_end": args.t_end / SCALE, "checkpoint_every": 10**7,
            "output_every": 10**7}
    rows = []
    for scheme in args.schemes:
        pipeline, over = SCHEMES[scheme]
        plain = None
        for delta in args.delta:
            for shifting in (False, True):
                mods = ([DELTASPH] if delta > 0 else []) + ([SHIFTING] if shifting else [])
                values = {**base, **over, **({"delta": delta} if delta > 0 else {})}
                out = keep / f"{scheme}-delta{delta:g}-{'on' if shifting else 'off'}"
                _, series, wall, failure = run_case(pipeline, values, out, mods)
                row = {"scheme": scheme, "delta": delta, "shifting": "on" if shifting else "off",
                       **figures_of(series, args.window), "wall_s": wall,
                       "end": failure or "ran"}
                if delta == 0 and not shifting:
                    plain = row["median_R*"]
                row["x_plain"] = plain / row["median_R*"] if plain else float("nan")
                rows.append(row)
                print(f"  {scheme} delta {delta:g} shifting {row['shifting']}: "
                      f"{wall:.0f} s ({out})", flush=True)
    print(f"\njets nx {args.nx}: median R_gradgamma* over t c0/L in "
          f"[{args.window[0]:g}, {args.window[1]:g}]")
    print_table(rows, [("scheme", ""), ("delta", "g"), ("shifting", ""), ("median_R*", ".4f"),
                       ("x_plain", ".2f"), ("dissipated/Ek0", ".2e"), ("unbooked/Ek0", ".2e"),
                       ("closest_pair", ".3f"), ("wall_s", ".0f"), ("end", "")], args.csv)
    if args.png:
        figure(rows, Path(args.png))


def figure(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for scheme, colour in (("heun", "tab:blue"), ("midpoint", "tab:orange")):
        for shifting, style in (("off", "o--"), ("on", "s-")):
            sel = [r for r in rows if r["scheme"] == scheme and r["shifting"] == shifting]
            if sel:
                ax.plot([max(r["dissipated/Ek0"], 1e-4) for r in sel],
                        [r["x_plain"] for r in sel], style, color=colour,
                        label=f"{scheme}, shifting {shifting}")
    ax.axhline(1.5, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("energy dissipated by delta-SPH to t c0/L = 6 / E_k(0)  (no delta: 1e-4)")
    ax.set_ylabel("median R_gradgamma* of the plain run / this run")
    ax.set_title("jets: free-surface residue against diffusion (delta 0 ... 0.1)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
