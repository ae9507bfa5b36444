"""Where the free-surface residue lives: R_gradgamma* and e_gradgamma split into surface,
near-surface and bulk particles, with and without particle shifting (issue 24).

Runs the jets (nx 60 by default) with the implicit midpoint (Anderson, tolerance 1e-8) and
with Heun (Co 0.5), each plain and with ``pipesph_shifting:shifting.toml``, and reads the
particle snapshots back. Every snapshot is classified as the shifting plugin does it, from
the snapshot's own positions (so the same classes for both variants): the Shepard factor
gamma_i = sum_j V_j W_ij; "surface": gamma_i < 0.8 (the plugin's ``gamma_surface``);
"near": within the kernel support 2h of a surface particle; "bulk": the rest. The
per-particle residue r_i = |V_i p_i u_i . grad gamma_i| (the summand of R_gradgamma, Eq. 51)
is recomputed there with grad gamma_i = sum_j V_j grad_i W_ij, at the snapshot's state
t_{n+1} (the series books it at the analysis' t*: the printed ratio "check" compares the two
sums over all particles at the snapshot times). R* = sum r_i L / (c0 E_k(0)) per class.

    python benchmarks/residue_split.py                         # nx 60 to t c0/L = 6, 4 runs
    python benchmarks/residue_split.py --schemes midpoint --figure docs/figures/residues
    python benchmarks/residue_split.py --set 'shift_normal="ops"' # options for the shifted runs
    python benchmarks/residue_split.py --with pipesph_deltasph:deltasph.toml  # delta+-SPH

Tables: (1) per class at t c0/L = 2 and 4: particles, sum_i m_i |e_gradgamma_i| / E_k(0)
(the integrated grad(gamma) energy exchange, Eq. 52) and its share; (2) per class, the median
over t c0/L in [2, 6] of R* and its share, with the series' own median R_gradgamma*
(every step, over the same window), the closest pair over the run and the largest
|E_total - E_total(0)| / E_k(0).
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _common import print_table, run_case, set_overrides

SHIFTING = "pipesph_shifting:shifting.toml"
CLASSES = ("surface", "near", "bulk")
SCHEMES = {
    "midpoint": ("pipesph:implicit_midpoint.toml",
                 {"solver": "anderson", "tolerance": 1e-8, "iterations": 60}),
    "heun": ("pipesph:heun.toml", {"courant": 0.5}),
}


def close_pairs(r, cutoff, block=512):
    """The pairs (i < j) with |r_i - r_j| < cutoff, brute force in blocks of rows (N of a few
    thousand: a fraction of a second)."""
    found = []
    for lo in range(0, len(r), block):
        d2 = ((r[lo:lo + block, None, :] - r[None, :, :]) ** 2).sum(-1)
        a, b = np.nonzero(d2 < cutoff * cutoff)
        a = a + lo
        keep = a < b
        found.append(np.column_stack([a[keep], b[keep]]))
    return np.concatenate(found)


def kernel_sums(x, y, m, rho, h, norm=7.0 / (64.0 * np.pi)):
    """gamma_i, grad gamma_i (N, 2) and the pairs (i < j) closer than 2h, with the quintic
    Wendland kernel (2-D), from positions alone (no periodicity: the jets are free)."""
    r = np.column_stack([x, y])
    vol = m / rho
    pairs = close_pairs(r, 2.0 * h)
    i, j = pairs[:, 0], pairs[:, 1]
    d = r[i] - r[j]
    q = np.sqrt((d ** 2).sum(1)) / h
    t = 2.0 - q
    w = norm / h ** 2 * (1.0 + 2.0 * q) * t ** 4
    gw = norm / h ** 4 * (-10.0) * t ** 3  # grad_i W_ij = gw (r_i - r_j)
    gamma = vol * norm / h ** 2 * 16.0
    gamma += np.bincount(i, vol[j] * w, len(x)) + np.bincount(j, vol[i] * w, len(x))
    grad = np.zeros((len(x), 2))
    for a in range(2):
        grad[:, a] = (np.bincount(i, vol[j] * gw * d[:, a], len(x))
                      - np.bincount(j, vol[i] * gw * d[:, a], len(x)))
    return gamma, grad, pairs


def classify(gamma, pairs, gamma_surface=0.8):
    """0 surface, 1 near (within 2h of a surface particle), 2 bulk."""
    surface = gamma < gamma_surface
    near = surface.copy()
    i, j = pairs[:, 0], pairs[:, 1]
    near[i[surface[j]]] = True
    near[j[surface[i]]] = True
    return np.where(surface, 0, np.where(near, 1, 2))


def analyse(particles, series, h):
    """Per snapshot: time, R* per class (3,), R* total recomputed, the series' R* nearest in
    time; and the classes and e_gradgamma per snapshot."""
    c0 = float(series.attrs["param_c0"])
    length = float(series.attrs.get("param_L", 1.0))
    ek0 = float(series["E_k"].values[0])
    star = length / (c0 * ek0)
    out = []
    ts = series["time"].values
    for k, t in enumerate(particles["time"].values):
        snap = {v: particles[v].values[k] for v in ("x", "y", "u", "v", "rho", "p", "m",
                                                    "e_gradgamma")}
        fluid = particles["kind"].values == 0
        snap = {v: a[fluid] for v, a in snap.items()}
        gamma, grad, pairs = kernel_sums(snap["x"], snap["y"], snap["m"], snap["rho"], h)
        cls = classify(gamma, pairs)
        vol = snap["m"] / snap["rho"]
        res = np.abs(vol * snap["p"] * (snap["u"] * grad[:, 0] + snap["v"] * grad[:, 1]))
        per = np.array([res[cls == c].sum() for c in range(3)]) * star
        n = int(np.argmin(np.abs(ts - t)))
        booked = float(series["R_gradgamma_star"].values[n]) if "R_gradgamma_star" in series \
            else np.nan
        energy = np.array([(snap["m"] * np.abs(snap["e_gradgamma"]))[cls == c].sum()
                           for c in range(3)]) / ek0
        out.append(dict(t=float(t), per=per, booked=booked, energy=energy,
                        count=np.bincount(cls, minlength=3)))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=60)
    ap.add_argument("--t-end", type=float, default=6.0, help="t c0/L")
    ap.add_argument("--every", type=float, default=0.1, help="snapshot interval, t c0/L")
    ap.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=list(SCHEMES))
    ap.add_argument("--variants", nargs="+", default=["off", "on"], choices=["off", "on"])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override for the runs with shifting")
    ap.add_argument("--with", dest="extra", action="append", default=[], metavar="MODIFIER",
                    help="another modifier for the runs with shifting, e.g. "
                         "pipesph_deltasph:deltasph.toml (delta+-SPH: delta-SPH with the shift)")
    ap.add_argument("--with-all", dest="extra_all", action="append", default=[],
                    metavar="MODIFIER", help="a modifier for every run, those without shifting too")
    ap.add_argument("--window", nargs=2, type=float, default=[2.0, 6.0], help="t c0/L")
    ap.add_argument("--figure", default=None, help="folder for residue_split.png")
    ap.add_argument("--keep", default=None, help="folder for the runs (default: a temp dir)")
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    sets = set_overrides(ap, args.set)
    import xarray as xr

    scale = 100.0  # t c0/L of the jets (c0 = 100 m/s, L = 1 m)
    dt = 0.5 * (2.0 / args.nx) / 100.0
    base = {"nx": args.nx, "t_end": args.t_end / scale, "checkpoint_every": 10**7,
            "output_every": max(1, round(args.every / scale / dt))}
    keep = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="pipesph-residue-"))
    lo, hi = args.window
    rows_e, rows_r, curves = [], [], {}
    for scheme in args.schemes:
        pipeline, over = SCHEMES[scheme]
        for label in args.variants:
            values = {**base, **over, **(sets if label == "on" else {})}
            mods = [*args.extra_all, *([SHIFTING, *args.extra] if label == "on" else [])]
            out = keep / f"{scheme}-{label}"
            result, series, wall, failure = run_case(pipeline, values, out, mods)
            with xr.open_dataset(out / "particles.nc") as ds:
                particles = ds.load()
            h = float(series.attrs["param_h_over_dx"]) * 2.0 / args.nx
            snaps = analyse(particles, series, h)
            t = np.array([s["t"] for s in snaps]) * scale
            per = np.array([s["per"] for s in snaps])
            booked = np.array([s["booked"] for s in snaps])
            curves[(scheme, label)] = (t, per)
            win = (t >= lo) & (t <= hi)
            ts = series["time"].values * scale
            swin = (ts >= lo) & (ts <= hi)
            r_series = series["R_gradgamma_star"].values
            e_tot = series["E_total"].values
            ek0 = float(series["E_k"].values[0])
            tot = per.sum(1)
            common = {"scheme": scheme, "shifting": label}
            row = {**common,
                   "median_R*_series": float(np.nanmedian(r_series[swin])),
                   "median_R*_snap": float(np.median(tot[win])),
                   "check_snap/series": float(np.median(tot[win] / booked[win])),
                   "closest_pair": float(np.nanmin(series["min_pair_distance"].values)),
                   "max_|dE|/Ek0": float(np.nanmax(np.abs(e_tot - e_tot[0]))) / ek0,
                   "end": f"stopped at {ts[-1]:.3g}" if failure else f"ran to {ts[-1]:.3g}"}
            for c, name in enumerate(CLASSES):
                row[f"R*_{name}"] = float(np.median(per[win, c]))
                row[f"share_{name}"] = float(np.median(per[win, c] / tot[win]))
            rows_r.append(row)
            for target in (2.0, 4.0):
                k = int(np.argmin(np.abs(t - target)))
                s = snaps[k]
                e = s["energy"]
                for c, name in enumerate(CLASSES):
                    rows_e.append({**common, "t c0/L": float(t[k]), "class": name,
                                   "particles": int(s["count"][c]),
                                   "sum m|e_gg|/Ek0": float(e[c]),
                                   "share": float(e[c] / e.sum()),
                                   "R*_snapshot": float(s["per"][c])})
            print(f"  {scheme} {label}: {wall:.0f} s ({out})", flush=True)
    print("\nper-particle e_gradgamma by class (snapshot classes, Shepard factor < 0.8 = surface)")
    print_table(rows_e, [("scheme", ""), ("shifting", ""), ("t c0/L", ".2f"), ("class", ""),
                         ("particles", "d"), ("sum m|e_gg|/Ek0", ".3e"), ("share", ".3f"),
                         ("R*_snapshot", ".4f")])
    print(f"\nR_gradgamma* by class, median over t c0/L in [{lo:g}, {hi:g}] (snapshots every "
          f"{args.every:g})")
    cols = [("scheme", ""), ("shifting", ""), ("median_R*_series", ".4f"),
            ("median_R*_snap", ".4f"), ("check_snap/series", ".3f")]
    cols += [(f"R*_{n}", ".4f") for n in CLASSES] + [(f"share_{n}", ".3f") for n in CLASSES]
    cols += [("closest_pair", ".3f"), ("max_|dE|/Ek0", ".2e"), ("end", "")]
    print_table(rows_r, cols, args.csv)
    for scheme in args.schemes:
        if ("on" in args.variants) and ("off" in args.variants):
            off = next(r for r in rows_r if r["scheme"] == scheme and r["shifting"] == "off")
            on = next(r for r in rows_r if r["scheme"] == scheme and r["shifting"] == "on")
            print(f"{scheme}: median R_gradgamma* over [{lo:g}, {hi:g}] off/on = "
                  f"x{off['median_R*_series'] / on['median_R*_series']:.2f} (series)")
    if args.figure:
        figure(curves, Path(args.figure))


def figure(curves, folder: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    schemes = sorted({s for s, _ in curves})
    fig, axes = plt.subplots(1, len(schemes), figsize=(6 * len(schemes), 4), squeeze=False)
    for ax, scheme in zip(axes[0], schemes):
        for (s, label), (t, per) in curves.items():
            if s != scheme:
                continue
            style = "-" if label == "on" else ":"
            for c, (name, color) in enumerate(zip(CLASSES, ("C0", "C1", "C2"))):
                ax.plot(t, per[:, c], style, color=color, label=f"{name}, shifting {label}")
        ax.set_xlabel("t c0 / L")
        ax.set_ylabel("R_gradgamma* of the class")
        ax.set_title(f"jets, {scheme}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = folder / "residue_split.png"
    fig.savefig(path, dpi=110)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
