"""The paper's scheme ranking on the viscous Taylor-Green vortex, as speed against error.

The paper (Sec. 5.2, Fig. 14) compares explicit Euler with the implicit midpoint on the
Taylor-Green vortex at Re 1000 (h/dx 4, c0 = 50, p0 = 3 rho0 U0^2) and finds the midpoint
better: Euler goes unstable, the midpoint keeps the energy and follows the analytic decay.
This runs every scheme pipesph ships on that case, for a few Courant numbers each, to
t U0/L = --turnovers, and reports for each run: wall time, steps, rate evaluations (the
scheme's; the a-posteriori analysis is off in every run so that it costs nothing), the L1
error of the speed against the analytic field at the particles' final positions
(benchmarks/_tgv_metric.py), E_k against the analytic decay, the closest pair, and whether
the run blew up. With --reference it also runs RK4 at a small Co on the same lattice (the
time-converged solution of the same spatial discretisation) and reports each run's distance
from it, two ways: ``dist_ref``, mean |u - u_ref| over particles matched by id, over the mean
|u_ref| (Lagrangian: it also counts particles that took other paths through the same flow),
and ``grid_dist_ref``, the same of the velocity fields smoothed onto a fixed nx x nx grid
(Gaussian, sigma = dx; Eulerian: the difference between the two flows). They measure the
time integration's error, which the analytic comparison hides under the spatial error.

    python benchmarks/scheme_ranking.py --nx 30 --reference       # docs/results.md's table
    python benchmarks/scheme_ranking.py --nx 40 --reference --only heun rk4 anderson exact
    python benchmarks/scheme_ranking.py --nx 30 --only heun rk4 --no-shifting

Shifting (``pipesph_shifting:shifting.toml``, its defaults) is on by default: without it the
particles pair up within a fifth of a turnover at Re 1000 and the error is the clumping's
(docs/results.md, "Particle shifting"). Run with NUMBA_NUM_THREADS=1 on a shared machine;
wall times are as measured, under whatever else the machine runs.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import print_table, run_case, set_overrides

SHIFTING = "pipesph_shifting:shifting.toml"
EXACT = "pipesph:modifiers/energy_exact.toml"
TGV_L = 2 * np.pi
ANDERSON = {"solver": "anderson", "tolerance": 1e-8, "iterations": 40}
FIXED_POINT = {"solver": "constant", "relaxation": 1.0, "tolerance": 1e-8, "iterations": 60}

# (scheme key, label, pipeline, Courant numbers, overrides, extra modifiers)
SCHEMES = [
    ("euler", "Euler", "pipesph:tgv_euler.toml", (0.2, 0.1, 0.05), {}, ()),
    ("heun", "Heun", "pipesph:tgv_heun.toml", (1.5, 1.0, 0.5), {}, ()),
    ("rk4", "RK4", "pipesph:tgv_rk4.toml", (6.0, 4.0, 2.0, 1.0), {}, ()),
    ("fixed", "midpoint fixed point 1e-8", "pipesph:tgv_implicit_midpoint.toml", (4.0, 2.0),
     FIXED_POINT, ()),
    ("anderson", "midpoint Anderson 1e-8", "pipesph:tgv_implicit_midpoint.toml",
     (6.0, 4.0, 2.0, 1.0), ANDERSON, ()),
    ("exact", "energy-exact midpoint", "pipesph:tgv_implicit_midpoint.toml", (4.0, 2.0), {},
     (EXACT,)),
    # the paper's own inner loop (10 evaluations per step whatever the residual, not converged
    # to a tolerance); not run by default (--only bell); docs/results.md's t = 0.5 table has it
    ("bell", "midpoint bell M=10", "pipesph:tgv_implicit_midpoint.toml", (0.5,), {}, ()),
]
DEFAULT = ("euler", "heun", "rk4", "fixed", "anderson", "exact")
REFERENCE = ("RK4 reference", "pipesph:tgv_rk4.toml", 0.25)


def final_state(run_dir: Path):
    """(t, id, r, u) of the last record of particles.nc, or None."""
    import xarray as xr

    path = run_dir / "particles.nc"
    if not path.exists():
        return None
    with xr.open_dataset(path) as ds:
        if ds.sizes.get("time", 0) == 0:
            return None
        last = ds.isel(time=-1).load()
    r = np.stack([last["x"].values, last["y"].values], axis=1)
    u = np.stack([last["u"].values, last["v"].values], axis=1)
    return float(last["time"]), last["id"].values, r, u


def measure(run_dir: Path, series, nx: int, re: float, t_end: float) -> dict:
    from _tgv_metric import tgv_errors

    from pipesph.cases.taylor_green import taylor_green_decay, taylor_green_velocity

    out = {}
    nu = TGV_L / re
    if series is not None and series.sizes.get("time", 0) > 1:
        t = series["time"].values
        ek = series["E_k"].values
        out["t_reached"] = float(t[-1]) / TGV_L
        finite = np.isfinite(ek)
        if finite[-1] and abs(t[-1] - t_end) < 1e-9 * t_end:
            exact = taylor_green_decay(t[-1], TGV_L, nu) ** 2
            out["Ek_err"] = float(ek[-1] / ek[0] / exact - 1.0)
        out["min_pair"] = float(np.nanmin(series["min_pair_distance"].values))
        if "shift_capped" in series:  # share of the particle-steps whose shift hit shift_max
            out["capped"] = float(np.nansum(series["shift_capped"].values)
                                  / (nx * nx * max(series.sizes["time"] - 1, 1)))
    state = final_state(run_dir)
    if state is not None and abs(state[0] - t_end) < 1e-9 * t_end and np.isfinite(state[3]).all():
        t, _, r, u = state
        ue = taylor_green_velocity(r, TGV_L, 1.0) * taylor_green_decay(t, TGV_L, nu)
        err = tgv_errors(r, u, ue, TGV_L, TGV_L / nx)
        out["L1"] = err["L1"]
        out["L1_smooth"] = err["L1_smooth"]
    return out


def distance_to(state, reference) -> float:
    """Mean |u - u_ref| over particles matched by id, over the mean |u_ref| (Lagrangian)."""
    if state is None or reference is None:
        return float("nan")
    a = state[3][np.argsort(state[1])]
    b = reference[3][np.argsort(reference[1])]
    return float(np.mean(np.linalg.norm(a - b, axis=1)) / np.mean(np.linalg.norm(b, axis=1)))


def grid_velocity(state, nx: int, sigma: float = 1.0, chunk: int = 256) -> np.ndarray:
    """The velocity on the nx x nx cell centres of the periodic box: Shepard-normalised
    Gaussian average of the particles' u (sigma dx, cut at 3 sigma)."""
    _, _, r, u = state
    dx = TGV_L / nx
    c = (np.arange(nx) + 0.5) * dx
    g = np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1).reshape(-1, 2)
    out = np.empty((len(g), 2))
    s2, cut2 = (sigma * dx) ** 2, (3 * sigma * dx) ** 2
    for start in range(0, len(g), chunk):
        d = g[start:start + chunk, None, :] - r[None, :, :]
        d -= TGV_L * np.round(d / TGV_L)
        q2 = np.sum(d * d, axis=2)
        w = np.where(q2 < cut2, np.exp(-0.5 * q2 / s2), 0.0)
        out[start:start + chunk] = (w @ u) / w.sum(axis=1)[:, None]
    return out


def grid_distance_to(state, reference, nx: int) -> float:
    """Mean |u - u_ref| of the smoothed fields on a fixed grid, over the mean |u_ref|
    (Eulerian: the difference between the two flows, not between particle labels)."""
    if state is None or reference is None:
        return float("nan")
    a, b = grid_velocity(state, nx), grid_velocity(reference, nx)
    return float(np.mean(np.linalg.norm(a - b, axis=1)) / np.mean(np.linalg.norm(b, axis=1)))


def warm_up(pipelines, modifiers, nx):
    """Compile every pipeline's kernels before timing (a few steps each, results dropped)."""
    for pipeline, mods in sorted(set((p, tuple(m)) for p, m in pipelines)):
        run_case(pipeline, {"nx": nx, "steps": 2, "analysis": False, "t_end": 1.0,
                            "output_every": 10**6, "checkpoint_every": 10**6},
                 modifiers=[*modifiers, *mods])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, nargs="+", default=[30, 40])
    ap.add_argument("--turnovers", type=float, default=1.0, help="t_end in t U0/L")
    ap.add_argument("--re", type=float, default=1000.0)
    ap.add_argument("--only", nargs="+", default=None,
                    help="scheme keys: " + " ".join(s[0] for s in SCHEMES))
    ap.add_argument("--courant", type=float, nargs="+", default=None,
                    help="these Courant numbers for every scheme instead of each one's list")
    ap.add_argument("--no-shifting", action="store_true")
    ap.add_argument("--reference", action="store_true",
                    help=f"also run {REFERENCE[0]} at Co {REFERENCE[2]} and report the distance to it")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
                    help="extra parameter for every run (as pipesph run --set)")
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    extra = set_overrides(ap, args.sets)
    modifiers = () if args.no_shifting else (SHIFTING,)
    t_end = args.turnovers * TGV_L
    schemes = [s for s in SCHEMES if s[0] in (args.only or DEFAULT)]
    runs = []
    for _key, label, pipeline, courants, over, mods in schemes:
        for co in (args.courant or courants):
            runs.append((label, pipeline, co, over, mods))
    if args.reference:
        runs.insert(0, (REFERENCE[0], REFERENCE[1], REFERENCE[2], {}, ()))
    warm_up([(p, m) for _, p, _, _, m in runs], modifiers, args.nx[0])
    print(f"# Taylor-Green Re {args.re:g}, h/dx 4, to t U0/L = {args.turnovers:g}, "
          f"shifting {'off' if args.no_shifting else 'on (defaults)'}", flush=True)
    rows = []
    for nx in args.nx:
        reference = None
        for label, pipeline, co, over, mods in runs:
            out = Path(tempfile.mkdtemp(prefix=f"pipesph-rank-{nx}-"))
            params = {"nx": nx, "Re": args.re, "courant": co, "t_end": t_end,
                      "analysis": False, "output_every": 10**6, "checkpoint_every": 10**6,
                      **over, **extra}
            start = time.perf_counter()
            result, series, wall, failure = run_case(pipeline, params, out,
                                                     [*modifiers, *mods])
            shown = label + (" [" + " ".join(f"{k}={v}" for k, v in extra.items()) + "]"
                             if extra else "")
            row = {"nx": nx, "scheme": shown, "Co": co, "wall_s": wall}
            info = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
            row["steps"] = int(info.get("steps", 0))
            row["evals"] = int(info.get("n_evals", 0))
            row["evals_per_step"] = row["evals"] / max(row["steps"], 1)
            row.update(measure(out, series, nx, float(params["Re"]), t_end))
            state = final_state(out)
            done = failure is None and info.get("status") == "finished"
            if label == REFERENCE[0]:
                reference = state if done else None
            elif args.reference:
                row["dist_ref"] = distance_to(state, reference) if done else float("nan")
                row["grid_dist_ref"] = (grid_distance_to(state, reference, nx) if done
                                        else float("nan"))
            status = info.get("status", "no run.json")
            if failure is not None and series is None:
                row["end"] = "failed: " + failure[:60]
            elif failure is not None:
                row["end"] = (f"blew up at t U0/L {row.get('t_reached', 0):.3g}: "
                              + failure.split(":", 1)[-1].strip()[:40])
            elif status != "finished":
                row["end"] = f"{status} at t U0/L {row.get('t_reached', 0):.3g}"
            else:
                row["end"] = "ok"
            row["elapsed_s"] = time.perf_counter() - start
            rows.append(row)
            print_table(rows[-1:], COLUMNS)
    print()
    print_table(rows, COLUMNS, args.csv)


COLUMNS = [("nx", "d"), ("scheme", ""), ("Co", "g"), ("wall_s", ".1f"), ("steps", "d"),
           ("evals", "d"), ("evals_per_step", ".2f"), ("L1", ".4f"), ("L1_smooth", ".4f"),
           ("Ek_err", "+.2e"), ("dist_ref", ".2e"), ("grid_dist_ref", ".2e"), ("min_pair", ".3f"),
           ("capped", ".1e"), ("end", "")]

if __name__ == "__main__":
    main()
