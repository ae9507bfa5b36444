"""pipesph against PySPH on the 2-D dam break, side by side: front error and wall time.

The problem is PySPH's ``pysph/examples/dam_break_2d.py``: a column 1 m wide and 2 m high
in a tank 4 m long, g = 9.81 m/s2, c0 = 10 sqrt(2 g 2 m), dx = 0.03 m by default, to
T = t sqrt(2 g / L) = 3. PySPH runs its example with ``--scheme`` (default ``aha``: Adami et
al.'s walls, as pipesph's) and its module-level viscosity ``nu`` replaced before the scheme
is built; pipesph runs ``pipelines/dam_break.toml`` at the nearest nx = round(L / dx), the
same nu. Both on the same number of threads (OMP_NUM_THREADS, NUMBA_NUM_THREADS), one after
the other in this one invocation (absolute times move 20-30% between invocations here).

Front: Z = (max fluid x + dx/2 - x_wall) / L against T, x_wall the upstream wall surface
(PySPH: its fluid starts at x = dx, the wall surface at dx/2, so Z is its raw x.max()),
errors against Koshizuka & Oka (1996) over T in [0.8, 3] as ``walls_validation.py front``.

    python benchmarks/pysph_dam_break.py --pysph-python /work/pysph/venv/bin/python
    python benchmarks/pysph_dam_break.py --nu 0.031 --scheme aha --threads 2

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
from walls_validation import KOSHIZUKA_OKA, errors, front  # noqa: E402

L, G = 1.0, 9.81
T_END = float(3.0 / np.sqrt(2 * G / L))

# PySPH child: the example with its module nu replaced, then the front of every output file
PYSPH_CHILD = r"""
import glob, json, os, re, sys, time
import numpy as np
import pysph.examples.dam_break_2d as db
db.nu = float(sys.argv[1])
out = sys.argv[sys.argv.index("-d") + 1]
app = db.DamBreak2D(fname="dam_break_2d")
start = time.time()
app.run(sys.argv[2:])
end = time.time()
from pysph.solver.utils import load
files = glob.glob(os.path.join(out, "*_[0-9]*.npz")) + glob.glob(os.path.join(out, "*_[0-9]*.hdf5"))
files.sort(key=lambda f: int(re.findall(r"_(\d+)\.(?:npz|hdf5)$", f)[0]))
t, z = [], []
for f in files:
    data = load(f)
    t.append(float(data["solver_data"]["t"]))
    z.append(float(np.array(data["arrays"]["fluid"].get("x"), dtype=float).max()))
print("PYSPH_CHILD " + json.dumps({"start": start, "end": end, "t": t, "xmax": z}))
"""


def run_pipesph(args, out: Path) -> dict:
    nx = int(round(L / args.dx))
    row, summary = pipesph_run(args, str(HERE.parent / "pipelines" / "dam_break.toml"), out,
                               [f"nx={nx}", f"nu={args.nu}", "output_every=20"])
    extra = "".join(f" {item}" for item in args.pipesph_set)
    row["setup"] = f"dam_break.toml nx={nx}{extra}"
    if summary is not None:
        row["T"], row["Z"] = front(out)
    return row


def run_pysph(args, out: Path, tmp: Path) -> dict:
    row, info = pysph_run(args, PYSPH_CHILD, [str(args.nu)],
                          ["--scheme", args.scheme, "--dx", repr(args.dx), "--tf", repr(T_END),
                           "-d", str(out)], tmp)
    row["setup"] = f"dam_break_2d --scheme {args.scheme} dx={args.dx}"
    if info is not None:
        row["T"] = np.array(info["t"]) * np.sqrt(2 * G / L)
        row["Z"] = np.array(info["xmax"]) / L  # its wall surface is at x = dx/2, fluid from dx
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_options(p)
    p.add_argument("--scheme", default="aha", help="PySPH's dam_break_2d --scheme")
    p.add_argument("--dx", type=float, default=0.03, help="particle spacing [m]")
    p.add_argument("--nu", type=float, default=0.0031, help="kinematic viscosity [m2/s]")
    a = p.parse_args()
    rows = run_both(a, run_pipesph, run_pysph, "pipesph-db-")
    print(f"dam break, dx = {a.dx:g} m, nu = {a.nu:g} m2/s, to T = 3, {a.threads} threads")
    print(f"{'code':8s} {'set-up':34s} {'wall s':>8s} {'solver s':>9s} {'K&O max rel':>12s} "
          f"{'K&O rms':>8s}")
    for row in rows:
        if "error" in row:
            print(f"{row['code']:8s} {row['setup']:34s} failed: {row['error']}")
            continue
        _n, rel, rms = errors(row["T"], row["Z"], KOSHIZUKA_OKA)
        print(f"{row['code']:8s} {row['setup']:34s} {row['wall']:8.1f} {row['solver']:9.1f} "
              f"{rel:12.3f} {rms:8.3f}")
    for row in rows:
        print(f"  {row['code']}: {row['cmd']}")


if __name__ == "__main__":
    main()
