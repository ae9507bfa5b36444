#!/usr/bin/env python
"""Walls against experiments: the dam-break surge front, the hydrostatic tank, the cavity.

    python benchmarks/walls_validation.py front RUN [RUN ...] [--png FIG]
    python benchmarks/walls_validation.py balance RUN [--times T ...]
    python benchmarks/walls_validation.py tank RUN
    python benchmarks/walls_validation.py cavity RUN [--png FIG]

front: Z = (max fluid x + dx/2 - x_wall) / L against T = t sqrt(2 g / L) from particles.nc
(x_wall the upstream wall surface, dx/2 behind the first fluid column), compared with the
measured points of Koshizuka & Oka (1996) and Martin & Moyce (1952, n^2 = 2, a = 1.125 in)
for T in [0.8, 3]: the largest relative error, the RMS error; the figure overlays both data
sets. tank: at the last snapshot, the RMS over the fluid of (p - rho0 g (H - y)) / (rho0 g
H), max |u| / sqrt(g H), the closest fluid-wall distance over dx. cavity: u along x = L/2
(Shepard interpolation of the fluid at the last snapshot) at Ghia, Ghia & Shin's (1982)
points, Re 100, and PySPH's cavity metric beside it (every particle, walls at their
velocity, averaged over the last 1 s); over the last 10% of the run the lid's input
P_wall_ext against the viscous dissipation D_mu.
Every run's parameters are read from its pipeline.resolved.toml.
"""
from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np
import xarray as xr
from pipesph_walls.booking import BOOKED_POWERS

#: (T, Z) measured, Koshizuka & Oka 1996 (as tabulated with PySPH's dam_break_2d example)
KOSHIZUKA_OKA = np.array([(0.0, 1.000), (0.381, 1.111), (0.769, 1.252), (1.153, 1.505),
                          (1.537, 1.892), (1.935, 2.241), (2.323, 2.615), (2.719, 3.003),
                          (3.096, 3.624)])
#: (T, Z) measured, Martin & Moyce 1952, n^2 = 2, a = 1.125 in
MARTIN_MOYCE = np.array([(0.849, 1.245), (1.212, 1.443), (1.602, 1.884), (2.283, 2.689),
                         (2.950, 3.728), (3.598, 4.528), (3.905, 4.999), (4.592, 5.841),
                         (4.961, 6.271), (5.316, 6.717)])
#: (y, u/U) on x = 0.5, Re 100 (Ghia, Ghia & Shin 1982, Table I)
GHIA_RE100 = np.array([(1.0, 1.0), (0.9766, 0.84123), (0.9688, 0.78871), (0.9609, 0.73722),
                       (0.9531, 0.68717), (0.8516, 0.23151), (0.7344, 0.00332),
                       (0.6172, -0.13641), (0.5, -0.20581), (0.4531, -0.2109),
                       (0.2813, -0.15662), (0.1719, -0.1015), (0.1016, -0.06434),
                       (0.0703, -0.04775), (0.0625, -0.04192), (0.0547, -0.03717), (0.0, 0.0)])


def parameters(run: Path) -> dict:
    return tomllib.loads((run / "pipeline.resolved.toml").read_text())["parameters"]


def front(run: Path):
    """T (n,), Z (n,) of a dam-break run."""
    par = parameters(run)
    L, g = float(par["L"]), -float(par["gravity"][-1])
    with xr.open_dataset(run / "particles.nc") as ds:
        fluid = ds["kind"].values == 0
        x = ds["x"].values[:, fluid]
        t = ds["time"].values
    dx = L / float(par["nx"])
    x_wall = x[0].min() - 0.5 * dx
    return t * np.sqrt(2 * g / L), (x.max(axis=1) + 0.5 * dx - x_wall) / L


def errors(T, Z, data, lo=0.8, hi=3.0):
    """(points compared, max relative error, RMS error [L]) of the front against the data
    points with lo <= T <= min(hi, the run's last T); NaN errors when no point is reached."""
    keep = (data[:, 0] >= lo) & (data[:, 0] <= hi) & (data[:, 0] <= T[-1])
    ref = data[keep]
    if not len(ref):  # the run ends before the first data point
        return 0, float("nan"), float("nan")
    got = np.interp(ref[:, 0], T, Z)
    rel = np.abs(got - ref[:, 1]) / ref[:, 1]
    return len(ref), float(rel.max()), float(np.sqrt(np.mean((got - ref[:, 1]) ** 2)))


def finish_figure(fig, ax, xlabel: str, ylabel: str, png) -> None:
    """Labels, legend, grid; saved to ``png`` (PNG, 130 dpi)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=130)
    print(png)


def cmd_front(runs, png):
    print(f"{'run':40s} {'nx':>4} {'nu':>8} {'K&O max rel':>12} {'K&O rms':>8} "
          f"{'M&M max rel':>12} {'M&M rms':>8}")
    curves = []
    for run in runs:
        T, Z = front(run)
        par = parameters(run)
        ko, mm = errors(T, Z, KOSHIZUKA_OKA), errors(T, Z, MARTIN_MOYCE)
        print(f"{str(run):40s} {int(par['nx']):4d} {float(par['nu']):8.4g} {ko[1]:12.3f} "
              f"{ko[2]:8.3f} {mm[1]:12.3f} {mm[2]:8.3f}")
        curves.append((run, par, T, Z))
    if png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 4))
        for _run, par, T, Z in curves:
            ax.plot(T, Z, label=f"pipesph L/dx = {int(par['nx'])}, nu = {float(par['nu']):g}, "
                              f"Co = {float(par.get('courant', 0.5)):g}")
        ax.plot(*KOSHIZUKA_OKA.T, "ks", mfc="none", label="Koshizuka & Oka 1996")
        ax.plot(*MARTIN_MOYCE.T, "k^", mfc="none", label="Martin & Moyce 1952 (n^2 = 2)")
        ax.set_xlim(0, 3.2)
        ax.set_ylim(1, 4.2)
        finish_figure(fig, ax, "T = t sqrt(2 g / L) [-]", "surge front z / L [-]", png)


def cmd_tank(run):
    par = parameters(run)
    H, g, rho0 = float(par["H"]), -float(par["gravity"][-1]), float(par["rho0"])
    dx = float(par["width"]) / float(par["nx"])
    with xr.open_dataset(run / "particles.nc") as ds:
        last = ds.isel(time=-1)
        kind = ds["kind"].values
        fluid, wall = kind == 0, kind != 0
        x, y = last["x"].values, last["y"].values
        p, u, v = last["p"].values[fluid], last["u"].values[fluid], last["v"].values[fluid]
        err = (p - rho0 * g * (H - y[fluid])) / (rho0 * g * H)
        fx, fy = x[fluid], y[fluid]
        wx, wy = x[wall], y[wall]
        near = np.min(np.hypot(fx[:, None] - wx[None, :], fy[:, None] - wy[None, :]))
        print(f"t = {float(last['time']):.4g} s, nx = {int(par['nx'])}: p RMS error "
              f"{np.sqrt(np.mean(err ** 2)):.4f} rho0 g H (max {np.abs(err).max():.4f}), "
              f"max |u| {np.hypot(u, v).max() / np.sqrt(g * H):.5f} sqrt(g H), closest "
              f"fluid-wall pair {near / dx:.3f} dx")


def cavity_profile(run):
    """(label, t, y points (n,), u/U at Ghia's interior points (n,)) of a cavity run."""
    from pipesph.physics.kernels import WENDLAND_QUINTIC as kernel

    par = parameters(run)
    L, U, nx = float(par["L"]), float(par["U"]), int(par["nx"])
    h = float(par["h_over_dx"]) * L / nx
    with xr.open_dataset(run / "particles.nc") as ds:
        last = ds.isel(time=-1)
        fluid = ds["kind"].values == 0
        x, y, u = (last[k].values[fluid] for k in ("x", "y", "u"))
        m, rho = last["m"].values[fluid], last["rho"].values[fluid]
        t = float(last["time"])
        p0 = float(ds.attrs["param_p0"]) / (float(ds.attrs["param_rho0"]) * U**2)
    ys = GHIA_RE100[1:-1, 0] * L
    r = np.hypot(x[None, :] - 0.5 * L, y[None, :] - ys[:, None])
    w = kernel.value(r, h, 2) * (m / rho)[None, :]
    label = f"pipesph {nx}^2, p0 = {p0:g} rho0 U^2, t = {t:g} s"
    return label, t, ys / L, (w @ u) / w.sum(axis=1) / U


def ghia_profile_all_kinds(snapshots, h: float, L: float, U: float):
    """u / U on x = L/2 at Ghia's interior points (n,), the metric of PySPH's cavity example:
    a kernel-weighted (Shepard) mean over every particle, walls included at their stored
    (prescribed) velocity, averaged over the snapshots. ``snapshots``: (x, y, u) arrays [m,
    m, m/s] of equal shape each; h [m] the Wendland kernel's smoothing length, the same for
    every code compared so that the numbers are the same measurement."""
    from pipesph.physics.kernels import WENDLAND_QUINTIC as kernel

    ys = GHIA_RE100[1:-1, 0] * L
    total = np.zeros(len(ys))
    for x, y, u in snapshots:
        w = kernel.value(np.hypot(x[None, :] - 0.5 * L, y[None, :] - ys[:, None]), h, 2)
        total += (w @ u) / w.sum(axis=1)
    return total / (len(snapshots) * U)


def cavity_snapshots(run: Path, window: float):
    """(x, y, u) of every particle, fluid and walls, in each snapshot of a pipesph cavity
    run with t >= t_last - window [s]."""
    with xr.open_dataset(run / "particles.nc") as ds:
        t = ds["time"].values
        keep = np.flatnonzero(t >= t[-1] - window - 1e-9)
        return [tuple(ds[k].values[i] for k in ("x", "y", "u")) for i in keep]


def cmd_cavity(runs, png):
    curves = []
    for run in runs:
        label, t, ys, got = cavity_profile(run)
        dev = got - GHIA_RE100[1:-1, 1]
        print(f"{run}: {label}: u on x = L/2 against Ghia et al. at {len(ys)} points: "
              f"max |u - u_Ghia| = {np.abs(dev).max():.4f} U (at y = "
              f"{ys[np.argmax(np.abs(dev))]:.4f} L), RMS {np.sqrt(np.mean(dev ** 2)):.4f} U")
        par = parameters(run)
        L, nx = float(par["L"]), int(par["nx"])
        snaps = cavity_snapshots(run, 1.0)
        dev_all = ghia_profile_all_kinds(snaps, float(par["h_over_dx"]) * L / nx, L,
                                         float(par["U"])) - GHIA_RE100[1:-1, 1]
        print(f"  PySPH's metric (every particle, walls at their velocity, mean of the "
              f"{len(snaps)} snapshots of the last 1 s): max {np.abs(dev_all).max():.4f} U, "
              f"RMS {np.sqrt(np.mean(dev_all ** 2)):.4f} U")
        curves.append((label, ys, got))
        with xr.open_dataset(run / "series.nc") as ser:
            if "D_mu" in ser:  # the lid's input against the viscous dissipation, last 10%
                t_s = ser["time"].values
                last = t_s >= 0.9 * t_s[-1]
                lid, diss = (float(ser[k].values[last].mean()) for k in ("P_wall_ext", "D_mu"))
                ek = ser["E_k"].values[last]
                rate = (ek[-1] - ek[0]) / (t_s[last][-1] - t_s[last][0])
                print(f"  over t = {t_s[last][0]:.2f}-{t_s[-1]:.2f} s: lid input P_wall_ext = "
                      f"{lid:.5g} W, viscous dissipation D_mu = {diss:.5g} W, ratio "
                      f"{lid / diss:.4f}; dE_k/dt = {rate:.3g} W")
    if png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 4.5))
        for label, ys, got in curves:
            ax.plot(got, ys, "-", label=label)
        ax.plot(GHIA_RE100[:, 1], GHIA_RE100[:, 0], "ks", mfc="none", label="Ghia et al. 1982")
        finish_figure(fig, ax, "u / U on x = L/2 [-]", "y / L [-]", png)


def cmd_balance(run, times):
    """The energy ledger of a wall run at the given times [s] (nearest records): E_k, E_c,
    E_g, E_mu (the walls' share), the integral of P_wall and E_shift, E_total's change, and
    what of it the booked powers leave over."""
    with xr.open_dataset(run / "series.nc") as s:
        t, dt = s["time"].values, s["dt"].values
        def integral(name):
            v = s[name].values if name in s else np.zeros_like(t)
            return np.concatenate([[0.0], np.cumsum(v[1:] * dt[1:])])
        booked = sum(integral(n) for n in BOOKED_POWERS)
        shift = s["E_shift"].values if "E_shift" in s else np.zeros_like(t)
        shift = np.concatenate([[0.0], shift[:-1]])  # seen one record later
        wall_mu = -integral("P_wall_mu")
        cols = {"E_k": s["E_k"].values, "E_c": s["E_c"].values, "E_g": s["E_g"].values,
                "E_mu": s["E_mu"].values, "walls' E_mu": wall_mu,
                "int P_wall": integral("P_wall"), "E_shift": shift,
                "dE_total": s["E_total"].values - s["E_total"].values[0]}
        cols["unbooked"] = cols["dE_total"] - booked - shift
    print(f"{'t [s]':>7s} " + " ".join(f"{k:>12s}" for k in cols))
    for want in times:
        k = int(np.argmin(np.abs(t - want)))
        print(f"{t[k]:7.3f} " + " ".join(f"{v[k]:12.5g}" for v in cols.values()))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("front", "tank", "cavity", "balance"))
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--png", default=None)
    p.add_argument("--times", type=float, nargs="+", default=[0.2, 0.4, 0.6, 0.8, 1.2, 1.6],
                   help="balance: the times [s] of the ledger's rows")
    a = p.parse_args()
    if a.what == "front":
        cmd_front(a.runs, a.png)
    elif a.what == "tank":
        for run in a.runs:
            cmd_tank(run)
    elif a.what == "balance":
        cmd_balance(a.runs[0], a.times)
    else:
        cmd_cavity(a.runs, a.png)


if __name__ == "__main__":
    main()
