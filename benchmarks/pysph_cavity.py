"""pipesph against PySPH on the lid-driven cavity, Re 100, side by side: profile error and time.

The problem is PySPH's ``pysph/examples/cavity.py`` (its default scheme, the transport
velocity formulation): a unit square, the lid at U = 1 m/s, c0 = 10 U, nu = U L / 100, nx^2
fluid particles, to t = 10 s. pipesph runs ``pipesph_walls:lid_driven_cavity_heun.toml`` (or
``--pipeline``, e.g. ``pipelines/lid_driven_cavity.toml``, with particle shifting) at the
same nx. Both on the same number of threads (OMP_NUM_THREADS, NUMBA_NUM_THREADS), one
after the other in this one invocation (absolute times move 20-30% between invocations here).

Error: u / U on x = L/2 against Ghia, Ghia & Shin (1982) at their 15 interior points, the same
measurement for both codes (``walls_validation.ghia_profile_all_kinds``): a Wendland-weighted
Shepard mean over every particle, walls at their stored velocity (the lid's U), with h = 2 dx
for both, averaged over the snapshots of the last 1 s. Beside it, PySPH's own figure: its
example's ``results.npz`` centreline (its kernel, a 101 x 101 grid, its last 5 outputs) read
at Ghia's points.

    python benchmarks/pysph_cavity.py --pysph-python /work/pysph/venv/bin/python
    python benchmarks/pysph_cavity.py --nx 50 --threads 1 --pipesph-set analysis=false

Without a PySPH interpreter the PySPH run is skipped with a message; ``wall s`` and
``solver s``: see ``benchmarks/_side_by_side.py``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _side_by_side import add_options, pipesph_run, pysph_run, run_both  # noqa: E402
from walls_validation import (  # noqa: E402
    GHIA_RE100,
    cavity_snapshots,
    ghia_profile_all_kinds,
    parameters,
)

L, U, WINDOW = 1.0, 1.0, 1.0

# PySPH child: the example, its own post-processing, then every particle of the last WINDOW s
PYSPH_CHILD = r"""
import glob, json, os, re, sys, time
import numpy as np
import pysph.examples.cavity as cav
window = float(sys.argv[1])
out = sys.argv[sys.argv.index("-d") + 1]
app = cav.LidDrivenCavity(fname="cavity")
start = time.time()
app.run(sys.argv[2:])
end = time.time()
app.post_process(app.info_filename)
from pysph.solver.utils import load
files = glob.glob(os.path.join(out, "*_[0-9]*.npz")) + glob.glob(os.path.join(out, "*_[0-9]*.hdf5"))
files.sort(key=lambda f: int(re.findall(r"_(\d+)\.(?:npz|hdf5)$", f)[0]))
snaps = [load(f) for f in files]
t_last = float(snaps[-1]["solver_data"]["t"])
xs, ys, us, ts = [], [], [], []
for data in snaps:
    t = float(data["solver_data"]["t"])
    if t < t_last - window - 1e-9:
        continue
    arrays = list(data["arrays"].values())
    ts.append(t)
    for name, dest in (("x", xs), ("y", ys), ("u", us)):
        dest.append(np.concatenate([np.asarray(a.get(name), dtype=float) for a in arrays]))
np.savez(os.path.join(out, "snapshots.npz"), t=np.array(ts), x=np.array(xs), y=np.array(ys),
         u=np.array(us))
print("PYSPH_CHILD " + json.dumps({"start": start, "end": end, "n": len(ts)}))
"""


def deviation(profile: np.ndarray) -> tuple[float, float]:
    """(max, RMS) of profile - u_Ghia at the interior points, in U."""
    dev = profile - GHIA_RE100[1:-1, 1]
    return float(np.abs(dev).max()), float(np.sqrt(np.mean(dev ** 2)))


def run_pipesph(args, out: Path) -> dict:
    row, summary = pipesph_run(args, args.pipeline, out,
                               [f"nx={args.nx}", f"t_end={args.t_end!r}"])
    extra = "".join(f" {item}" for item in args.pipesph_set)
    row["setup"] = f"{Path(args.pipeline.split(':')[-1]).stem} nx={args.nx}{extra}"
    if summary is None:
        return row
    par = parameters(out)
    snaps = cavity_snapshots(out, WINDOW)
    h = float(par["h_over_dx"]) * L / args.nx
    row.update(snapshots=len(snaps), own=None,
               same=deviation(ghia_profile_all_kinds(snaps, h, L, U)))
    return row


def run_pysph(args, out: Path, tmp: Path) -> dict:
    row, info = pysph_run(args, PYSPH_CHILD, [repr(WINDOW)],
                          ["--nx", str(args.nx), "--tf", repr(args.t_end), "-d", str(out)], tmp)
    row["setup"] = f"cavity --nx {args.nx} (tvf)"
    if info is None:
        return row
    with np.load(out / "snapshots.npz") as snap:
        snaps = list(zip(snap["x"], snap["y"], snap["u"]))
        row["particles"] = int(snap["x"].shape[1])
    row["snapshots"] = len(snaps)
    row["same"] = deviation(ghia_profile_all_kinds(snaps, 2.0 * L / args.nx, L, U))
    own = out / "results.npz"
    row["own"] = None
    if own.exists():  # PySPH's own centreline, u_c(y) on its 101-point grid
        with np.load(own) as res:
            row["own"] = deviation(np.interp(GHIA_RE100[1:-1, 0], res["x"], res["u_c"]))
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_options(p)
    p.add_argument("--nx", type=int, default=50, help="fluid particles per side")
    p.add_argument("--pipeline", default="pipesph_walls:lid_driven_cavity_heun.toml",
                   help="pipesph's cavity pipeline (pipelines/lid_driven_cavity.toml: with "
                        "particle shifting)")
    p.add_argument("--t-end", type=float, default=10.0,
                   help="end time [s] (10: Ghia's steady state, as PySPH's example)")
    a = p.parse_args()
    rows = run_both(a, run_pipesph, run_pysph, "pipesph-cavity-")
    print(f"lid-driven cavity Re 100, {a.nx}^2 fluid particles, to t = {a.t_end:g} s, "
          f"{a.threads} threads; |u - u_Ghia| / U at 15 points, mean of the last {WINDOW:g} s")
    print(f"{'code':8s} {'set-up':44s} {'particles':>9s} {'wall s':>8s} {'solver s':>9s} "
          f"{'max':>7s} {'RMS':>7s} {'own max':>8s} {'own RMS':>8s}")
    for row in rows:
        if "error" in row:
            print(f"{row['code']:8s} {row['setup']:44s} failed: {row['error']}")
            continue
        own = row["own"] or (float("nan"), float("nan"))
        print(f"{row['code']:8s} {row['setup']:44s} {row['particles']:9d} {row['wall']:8.1f} "
              f"{row['solver']:9.1f} {row['same'][0]:7.4f} {row['same'][1]:7.4f} "
              f"{own[0]:8.4f} {own[1]:8.4f}")
    for row in rows:
        print(f"  {row['code']}: {row['cmd']}")


if __name__ == "__main__":
    main()
