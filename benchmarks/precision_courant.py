"""The paper's "optimal Courant number" (Fig. 8) and floating-point precision (issue 9.3).

Max R_Dt* over the jets run for explicit Euler and Heun across Co, in float64 and float32.
In float64 R_Dt falls as Co (Euler) and Co^2 (Heun) with no optimum; in float32 round-off in
the stored density sets a floor, below which R_Dt rises again as Co falls.

    python benchmarks/precision_courant.py [--nx 40] [--periods 1] [--csv out.csv]
"""
from __future__ import annotations

import argparse

from _common import max_abs, print_table, run_case


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=40)
    ap.add_argument("--periods", type=float, default=1.0, help="t c0 / L")
    ap.add_argument("--courants", type=float, nargs="+",
                    default=[0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005])
    ap.add_argument("--precisions", nargs="+", default=["float64", "float32"])
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    rows = []
    for precision in args.precisions:
        for scheme in ("euler", "heun"):
            run_case(scheme, {"nx": 16, "t_end": 1e-4, "precision": precision})  # compile
            for co in args.courants:
                result, series, wall, failure = run_case(scheme, {
                    "nx": args.nx, "t_end": args.periods * 0.01, "courant": co,
                    "precision": precision, "output_every": 10**6, "checkpoint_every": 10**6})
                rows.append({"precision": precision, "scheme": scheme, "courant": co,
                             "max_R_dt_star": max_abs(series, "R_dt_star"),
                             "max_dE_total": max_abs(series, "dE_total_star"),
                             "wall_s": wall, "status": failure or "ok"})
                print_table(rows[-1:], COLUMNS)
    print()
    print_table(rows, COLUMNS, args.csv)


COLUMNS = [("precision", ""), ("scheme", ""), ("courant", ".4g"), ("max_R_dt_star", ".3e"),
           ("max_dE_total", ".3e"), ("wall_s", ".1f"), ("status", "")]

if __name__ == "__main__":
    main()
